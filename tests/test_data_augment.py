"""Augmentation: HSV limits, centroid-preserving similarity, points/masks/K moved together,
background replacement, object pasting with the overlap limit and occluders with the cover limit."""
import cv2
import numpy as np
import pytest

from singleshot6d.data.augment import (
    Augmentation,
    hsv_jitter,
    occlude,
    paste_object,
    random_similarity,
    resize_sample,
)
from singleshot6d.data.linemod import linemod_object, read_linemod
from singleshot6d.data.meshes import builtin_mesh
from singleshot6d.data.render import RenderMesh, render
from singleshot6d.data.synthesize import synthesize
from singleshot6d.data.linemod import scaled_camera
from singleshot6d.data.poses import PoseRanges
from singleshot6d.geometry import project

SIZE = (160, 120)


class ConstantBackground:
    def sample(self, rng, size):
        return np.full((size[1], size[0], 3), (10, 200, 30), dtype=np.uint8)


@pytest.fixture(scope="module")
def samples(tmp_path_factory):
    out = tmp_path_factory.mktemp("aug") / "ds"
    # objects 25–50 px across in these 160×120 images, so that silhouettes compare well at 96 px
    synthesize(out, objects=["duck", "camera"], num_train=4, num_test=0, seed=5, image_size=SIZE, progress=False,
               pose_ranges=PoseRanges(span_px=(100.0, 200.0)))
    result = {}
    for cls, name in enumerate(["duck", "camera"]):
        model = linemod_object(out / "linemod", name, cls)
        result[name] = (model, [r.load() for r in read_linemod(out / "linemod", name, "train", model, K=scaled_camera(SIZE))])
    return result


def test_hsv_jitter_limits():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (40, 50, 3), dtype=np.uint8)
    same = hsv_jitter(image, rng, hue=0.0, saturation=1.0, exposure=1.0)
    assert np.abs(same.astype(int) - image).max() <= 8  # 8-bit HSV round trip only
    assert np.abs(same.astype(int) - image).mean() < 1
    for _ in range(20):
        out = hsv_jitter(image, rng, hue=0.1, saturation=1.0, exposure=1.0)
        np.testing.assert_allclose(out.max(-1), image.max(-1), atol=2)  # value untouched
        h0 = cv2.cvtColor(image, cv2.COLOR_RGB2HSV_FULL)[..., 0].astype(int)
        h1 = cv2.cvtColor(out, cv2.COLOR_RGB2HSV_FULL)[..., 0].astype(int)
        saturated = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)[..., 1] > 150
        d = np.abs((h1 - h0 + 128) % 256 - 128)[saturated]
        assert d.max() <= 0.1 * 256 + 3
    v = [cv2.cvtColor(hsv_jitter(image, rng, 0.0, 1.0, 1.5), cv2.COLOR_RGB2HSV)[..., 2].mean() for _ in range(50)]
    ratio = np.array(v) / cv2.cvtColor(image, cv2.COLOR_RGB2HSV)[..., 2].mean()
    assert ratio.min() >= 1 / 1.5 - 0.02 and ratio.max() <= 1.5 + 0.02 and ratio.min() < 0.9 < 1.1 < ratio.max()


def test_similarity_keeps_centroids_inside():
    rng = np.random.default_rng(1)
    width, height = SIZE
    for _ in range(300):
        c = rng.uniform([0, 0], [width - 1, height - 1], size=(int(rng.integers(1, 4)), 2))
        A = random_similarity(rng, SIZE, c, 0.2, 0.2)
        s = A[0, 0]
        assert A[1, 1] == s and 0.8 <= s <= 1.2 and A[0, 1] == A[1, 0] == 0
        moved = c @ A[:2, :2].T + A[:2, 2]
        assert ((moved >= -1e-9) & (moved <= np.array([width - 1, height - 1]) + 1e-9)).all()
        shift = A[:2, 2] - (1 - s) * np.array([(width - 1) / 2, (height - 1) / 2])
        assert (np.abs(shift) <= 0.2 * np.array([width - 1, height - 1]) + 1e-9).all()


def _silhouette(model, K, R, t, size):
    return render([RenderMesh.from_mesh(builtin_mesh(model.name))], [(R, t)], K, (size, size)).full_masks[0]


def test_augmented_points_land_on_the_object(samples):
    model, loaded = samples["duck"]
    aug = Augmentation(ConstantBackground())
    rng = np.random.default_rng(2)
    offsets = []
    for sample in loaded:
        for _ in range(3):
            out = aug(sample, rng, 96)
            ann, = out.objects
            assert out.image.shape == (96, 96, 3) and ann.mask.shape == (96, 96)
            # points, K and the pose stay one consistent projection
            assert np.abs(ann.points - project(model.control_points, out.K, ann.R, ann.t)).max() < 1e-3  # PnP pose
            # ... and match what is in the image: the object's silhouette at the new K is the mask
            sil = _silhouette(model, out.K, ann.R, ann.t, 96)
            assert (sil & ann.mask).sum() / (sil | ann.mask).sum() > 0.85
            c = np.round(ann.points[0]).astype(int)
            assert 0 <= c[0] < 96 and 0 <= c[1] < 96  # centroid cell stays valid
            # the mask's pixels moved like the points did (centre of the mask vs of the silhouette)
            ys, xs = np.nonzero(ann.mask)
            sil_ys, sil_xs = np.nonzero(sil)
            offsets.append((xs.mean() - sil_xs.mean(), ys.mean() - sil_ys.mean()))
    offsets = np.array(offsets)
    assert np.abs(offsets).max() < 1.0  # nearest-neighbour resampling of a small mask
    assert np.abs(offsets.mean(axis=0)).max() < 0.25  # no systematic shift (half a pixel would show)


def test_background_replaced_through_mask(samples):
    _, loaded = samples["camera"]
    aug = Augmentation(ConstantBackground(), hue=0.0, saturation=1.0, exposure=1.0, scale_jitter=0.0,
                       translate_jitter=0.0)
    out = aug(loaded[0], np.random.default_rng(3), 64)
    ann, = out.objects
    outside = out.image[~ann.mask].astype(int)
    assert np.abs(outside - (10, 200, 30)).max() <= 8
    plain = resize_sample(loaded[0], 64)
    assert np.abs(out.image[ann.mask].astype(int) - plain.image[ann.mask]).max() <= 8


def test_paste_respects_overlap_and_moves_points(samples):
    duck_model, ducks = samples["duck"]
    cam_model, cams = samples["camera"]
    rng = np.random.default_rng(4)
    pasted_any = False
    for max_overlap in (0.0, 0.3):
        for base in ducks:
            out = paste_object(base, cams[0], rng, max_overlap=max_overlap, tries=20)
            if out is None:
                continue
            pasted_any = True
            old, new = out.objects
            covered = (base.objects[0].mask & new.mask).sum() / base.objects[0].mask.sum()
            assert covered <= max_overlap + 1e-12
            np.testing.assert_array_equal(old.mask, base.objects[0].mask & ~new.mask)
            assert new.R is None and new.cls == cams[0].objects[0].cls
            shift = new.points - cams[0].objects[0].points
            np.testing.assert_allclose(shift, shift[0] + 0 * shift)  # one translation for all 9 points
            # the pasted pixels are the donor's object pixels, shifted by that translation
            dx, dy = np.round(shift[0]).astype(int)
            ys, xs = np.nonzero(new.mask)
            np.testing.assert_array_equal(out.image[ys, xs], cams[0].image[ys - dy, xs - dx])
            assert cams[0].objects[0].mask[ys - dy, xs - dx].all()
    assert pasted_any


def test_augmentation_is_deterministic(samples):
    _, loaded = samples["duck"]
    aug = Augmentation(ConstantBackground(), paste_max=2)
    donor = lambda rng: samples["camera"][1][int(rng.integers(4))]  # noqa: E731
    a = aug(loaded[1], np.random.default_rng(9), 64, donor)
    b = aug(loaded[1], np.random.default_rng(9), 64, donor)
    np.testing.assert_array_equal(a.image, b.image)
    assert len(a.objects) == len(b.objects) > len(loaded[1].objects)  # objects were pasted, the same
    for x, y in zip(a.objects, b.objects):
        np.testing.assert_array_equal(x.points, y.points)


class StripedTexture:
    """Occluder textures unlike the constant background: vertical magenta stripes."""

    def sample(self, rng, size):
        out = np.zeros((size[1], size[0], 3), dtype=np.uint8)
        out[:, ::2] = (250, 0, 250)
        return out


def test_occluders_cover_at_most_the_limit_and_keep_the_points(samples):
    _, loaded = samples["duck"]
    rng = np.random.default_rng(4)
    covered = []
    for sample in loaded:
        sample = resize_sample(sample, 96)
        for _ in range(10):
            out = occlude(sample, rng, StripedTexture(), count=1, max_cover=0.4)
            (before,), (after,) = sample.objects, out.objects
            np.testing.assert_array_equal(after.points, before.points)  # an occluded object is still there
            lost = before.mask & ~after.mask
            assert not (after.mask & ~before.mask).any()
            assert lost.sum() <= 0.4 * before.mask.sum()
            changed = (out.image != sample.image).any(axis=-1)
            # the masks lose exactly the pixels painted over them; nothing is drawn far from the object
            assert (changed & before.mask).sum() <= lost.sum() and not (lost & ~changed & (sample.image != (250, 0, 250)).any(-1)).any()
            ys, xs = np.nonzero(before.mask)
            box = np.hypot(np.ptp(xs) + 1, np.ptp(ys) + 1)
            cy, cx = np.nonzero(changed)
            if len(cx):
                assert np.hypot(cx[:, None] - xs[None], cy[:, None] - ys[None]).min(axis=1).max() <= 0.5 * box + 2
            covered.append(lost.sum() / before.mask.sum())
    covered = np.array(covered)
    assert (covered > 0.05).mean() > 0.5 and covered.max() <= 0.4  # most draws hide a part of the object


def test_occluders_need_masks_and_are_off_by_default(samples):
    _, loaded = samples["duck"]
    sample = resize_sample(loaded[0], 64)
    plain = Augmentation(ConstantBackground(), hue=0.0, saturation=1.0, exposure=1.0, scale_jitter=0.0,
                         translate_jitter=0.0)
    with_occluders = Augmentation(StripedTexture(), hue=0.0, saturation=1.0, exposure=1.0, scale_jitter=0.0,
                                  translate_jitter=0.0, background_prob=0.0, occluder_max=3, occluder_max_cover=0.5)
    assert Augmentation().occluder_max == 0
    np.testing.assert_array_equal(plain(sample, np.random.default_rng(1), 64).objects[0].mask, sample.objects[0].mask)
    drawn = [with_occluders(sample, np.random.default_rng(k), 64) for k in range(8)]
    assert any(d.objects[0].mask.sum() < sample.objects[0].mask.sum() for d in drawn)
    no_mask = sample.__class__(**{**sample.__dict__, "objects": [sample.objects[0].__class__(
        **{**sample.objects[0].__dict__, "mask": None})]})
    with pytest.raises(ValueError, match="occluder"):
        occlude(no_mask, np.random.default_rng(0), StripedTexture(), count=1)
