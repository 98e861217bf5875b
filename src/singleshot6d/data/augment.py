"""The paper's training augmentation, in OpenCV/numpy (docs/method.md, "Training recipe").

All geometric steps are one similarity ``A`` (scale about the image centre + translation) fused with
the squash to the network's square, so an image is warped once; the 9 points, the masks and the
intrinsics move by exactly the same matrix. Order: paste objects cut from other training images
(multi-object) → warp to the square → replace the background through the masks → occluders over the
objects → HSV jitter.
No horizontal flip: the mirror image of an asymmetric object is not a pose of it.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import cv2
import numpy as np

from singleshot6d.data.backgrounds import BackgroundSource
from singleshot6d.data.sample import ObjectAnnotation, Sample


def random_scale_factor(rng: np.random.Generator, limit: float) -> float:
    """A factor in [1, limit], inverted with probability 1/2 (as the released code's ``rand_scale``)."""
    s = rng.uniform(1.0, limit)
    return s if rng.random() < 0.5 else 1.0 / s


def hsv_jitter(
    image: np.ndarray,
    rng: np.random.Generator,
    hue: float = 0.1,
    saturation: float = 1.5,
    exposure: float = 1.5,
) -> np.ndarray:
    """Shift hue by up to ±``hue`` of the hue circle, scale saturation and value (exposure) by up to
    ``saturation`` / ``exposure`` or their inverse. uint8 (H,W,3) RGB in and out.

    Works in OpenCV's 8-bit HSV with lookup tables (fast); the 8-bit round trip alone moves a
    channel by a few levels at most, as the released code's 8-bit PIL HSV did.
    """
    shift = rng.uniform(-hue, hue) * 256.0  # OpenCV "full" uint8 hue: 0..255 is the whole circle
    s_scale = random_scale_factor(rng, saturation)
    v_scale = random_scale_factor(rng, exposure)
    values = np.arange(256, dtype=np.float64)
    lut = np.empty((256, 1, 3), dtype=np.uint8)
    lut[:, 0, 0] = np.mod(np.round(values + shift), 256)
    lut[:, 0, 1] = np.clip(np.round(values * s_scale), 0, 255)
    lut[:, 0, 2] = np.clip(np.round(values * v_scale), 0, 255)
    hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV_FULL)
    return cv2.cvtColor(cv2.LUT(hsv, lut), cv2.COLOR_HSV2RGB_FULL)


def random_similarity(
    rng: np.random.Generator,
    size: tuple[int, int],
    centroids: np.ndarray,
    scale_jitter: float = 0.2,
    translate_jitter: float = 0.2,
) -> np.ndarray:
    """(3,3) ``A``: scale by U(1 − scale_jitter, 1 + scale_jitter) about the image centre, then
    translate by up to ``translate_jitter`` × (width, height).

    The translation is drawn from the range that keeps every centroid (M,2) px that lies inside
    the image inside it (so its grid cell stays valid); if the scale leaves no such range, the
    scale is reset to 1 (then no translation always works).
    """
    width, height = size
    centre = np.array([(width - 1) / 2, (height - 1) / 2])
    limit = np.array([width - 1, height - 1], dtype=np.float64)
    c = np.asarray(centroids, dtype=np.float64).reshape(-1, 2)
    c = c[((c >= 0) & (c <= limit)).all(axis=1)]
    for s in (rng.uniform(1 - scale_jitter, 1 + scale_jitter), 1.0):
        moved = s * (c - centre) + centre
        lo = np.maximum(-translate_jitter * limit, (-moved).max(axis=0, initial=-np.inf))
        hi = np.minimum(translate_jitter * limit, (limit - moved).min(axis=0, initial=np.inf))
        if (lo <= hi).all():
            t = rng.uniform(lo, hi)
            return np.array([[s, 0, (1 - s) * centre[0] + t[0]], [0, s, (1 - s) * centre[1] + t[1]], [0, 0, 1]])
    raise AssertionError("unreachable: scale 1 and no translation keep every centroid")


def warp_sample(sample: Sample, M: np.ndarray, out_size: tuple[int, int], border_value: int = 127) -> Sample:
    """Warp image (bilinear), masks (nearest), points and K by the (3,3) affine ``M`` into an image of
    ``out_size`` (width, height). R and t stay valid: the new K is ``M @ K``."""
    M2 = M[:2].astype(np.float64)
    image = cv2.warpAffine(sample.image, M2, out_size, flags=cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=(border_value,) * 3)
    objects = []
    for o in sample.objects:
        mask = None
        if o.mask is not None:
            mask = cv2.warpAffine(o.mask.view(np.uint8), M2, out_size, flags=cv2.INTER_NEAREST).astype(bool)
        points = o.points @ M2[:, :2].T + M2[:, 2]
        objects.append(replace(o, points=points, mask=mask))
    return replace(sample, image=image, K=M @ sample.K, objects=objects)


def squash_matrix(size: tuple[int, int], out_size: tuple[int, int]) -> np.ndarray:
    """(3,3) resize of an image of ``size`` to ``out_size`` (both (width, height)); pixel centres kept."""
    sx, sy = out_size[0] / size[0], out_size[1] / size[1]
    return np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5], [0, 0, 1.0]])


def union_mask(sample: Sample) -> np.ndarray:
    """bool (H,W) union of the object masks; ValueError when an object has none."""
    mask = np.zeros(sample.image.shape[:2], dtype=bool)
    for o in sample.objects:
        if o.mask is None:
            raise ValueError(f"{sample.path}: an object (cls {o.cls}) has no mask; background replacement and "
                             f"object pasting need masks (set background_prob=0 and paste_max=0 for this data)")
        mask |= o.mask
    return mask


def replace_background(image: np.ndarray, mask: np.ndarray, background: np.ndarray) -> np.ndarray:
    """``image`` where ``mask`` (H,W) bool, else ``background`` (H,W,3) (a new array)."""
    out = background.copy()
    cv2.copyTo(image, mask.view(np.uint8), out)
    return out


def paste_object(
    sample: Sample,
    donor: Sample,
    rng: np.random.Generator,
    max_overlap: float = 0.5,
    tries: int = 10,
) -> Sample | None:
    """Paste one object of ``donor`` (cut through its mask) at a random place in ``sample``.

    The donor's points move by the same translation; its pose is dropped (R, t None: a 2D shift is
    no 3D motion). A place is accepted when the pasted object covers at most ``max_overlap`` of
    each existing object's visible area and its centroid lies in the image. Returns None when no
    place was found in ``tries`` draws (or the donor has no object with a non-empty mask).
    """
    candidates = [o for o in donor.objects if o.mask is not None and o.mask.any()]
    if not candidates:
        return None
    obj = candidates[int(rng.integers(len(candidates)))]
    ys, xs = np.nonzero(obj.mask)
    y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    patch_mask = obj.mask[y0:y1, x0:x1]
    patch = donor.image[y0:y1, x0:x1]
    height, width = sample.image.shape[:2]
    masks = [o.mask for o in sample.objects]
    if any(m is None for m in masks):
        union_mask(sample)  # raises the explanatory error
    areas = [max(int(m.sum()), 1) for m in masks]
    for _ in range(tries):
        # top-left corner of the patch; the centroid must land inside the image
        cx, cy = obj.points[0] - (x0, y0)
        nx = int(rng.integers(int(np.ceil(-cx)), int(np.floor(width - 1 - cx)) + 1))
        ny = int(rng.integers(int(np.ceil(-cy)), int(np.floor(height - 1 - cy)) + 1))
        pasted = np.zeros((height, width), dtype=bool)
        sx0, sy0 = max(nx, 0), max(ny, 0)
        sx1, sy1 = min(nx + patch.shape[1], width), min(ny + patch.shape[0], height)
        if sx1 <= sx0 or sy1 <= sy0:
            continue
        region = patch_mask[sy0 - ny : sy1 - ny, sx0 - nx : sx1 - nx]
        pasted[sy0:sy1, sx0:sx1] = region
        if any((m & pasted).sum() > max_overlap * a for m, a in zip(masks, areas)):
            continue
        image = sample.image.copy()
        image[sy0:sy1, sx0:sx1][region] = patch[sy0 - ny : sy1 - ny, sx0 - nx : sx1 - nx][region]
        objects = [replace(o, mask=o.mask & ~pasted) for o in sample.objects]
        shift = np.array([nx - x0, ny - y0], dtype=np.float64)
        objects.append(ObjectAnnotation(obj.cls, obj.obj_id, obj.points + shift, None, None, pasted))
        return replace(sample, image=image, objects=objects)
    return None


def occluder_mask(rng: np.random.Generator, size: tuple[int, int], centre: np.ndarray, radius: float) -> np.ndarray:
    """bool (H,W) of a random blob for an image of ``size`` (width, height): an ellipse or a star-shaped
    polygon of 5–9 vertices, ``radius`` px (its vertices at 0.4–1 of it) about ``centre`` (2,) px."""
    mask = np.zeros((size[1], size[0]), dtype=np.uint8)
    c = np.asarray(centre, dtype=np.float64)
    if rng.random() < 0.3:
        axes = (max(1, int(radius * rng.uniform(0.4, 1.0))), max(1, int(radius * rng.uniform(0.4, 1.0))))
        cv2.ellipse(mask, (int(c[0]), int(c[1])), axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    else:
        n = int(rng.integers(5, 10))
        angles = np.sort(rng.uniform(0, 2 * np.pi, n))
        r = radius * rng.uniform(0.4, 1.0, n)
        pts = c + np.stack([r * np.cos(angles), r * np.sin(angles)], axis=1)
        cv2.fillPoly(mask, [np.round(pts).astype(np.int32)], 1)
    return mask.astype(bool)


def occlude(
    sample: Sample,
    rng: np.random.Generator,
    textures: BackgroundSource,
    count: int,
    max_cover: float = 0.5,
    tries: int = 10,
) -> Sample:
    """Draw ``count`` occluders over the objects of ``sample``: blobs (:func:`occluder_mask`) 0.15–0.5
    of an object's box diagonal across, on a point of its edge, filled with a texture of ``textures``
    shaded by 0.5–1.2. Each covers at most ``max_cover`` of every object's visible area (else it is
    drawn again, smaller, up to ``tries`` times, then left out). The points stay (an occluded object is
    still there); the masks lose the covered pixels. Objects without a mask: ValueError naming the file."""
    masks = [o.mask for o in sample.objects]
    if any(m is None for m in masks):
        raise ValueError(f"{sample.path}: an object has no mask; occluders need masks (data.augment.occluder_max=0)")
    image, masks = sample.image, list(masks)
    size = sample.size
    for _ in range(count):
        live = [k for k, m in enumerate(masks) if m.any()]
        if not live:
            break
        target = masks[live[int(rng.integers(len(live)))]]
        ys, xs = np.nonzero(target)
        diagonal = float(np.hypot(xs.max() - xs.min() + 1, ys.max() - ys.min() + 1))
        pick = int(rng.integers(len(xs)))
        centre = np.array([xs[pick], ys[pick]], dtype=np.float64)
        radius = diagonal * rng.uniform(0.15, 0.5) / 2
        areas = [max(int(m.sum()), 1) for m in masks]
        for _ in range(tries):
            blob = occluder_mask(rng, size, centre, radius)
            if blob.any() and all((m & blob).sum() <= max_cover * a for m, a in zip(masks, areas)):
                shade = rng.uniform(0.5, 1.2)
                texture = np.clip(textures.sample(rng, size).astype(np.float32) * shade, 0, 255).astype(np.uint8)
                image = image.copy() if image is sample.image else image
                cv2.copyTo(texture, blob.view(np.uint8), image)
                masks = [m & ~blob for m in masks]
                break
            radius *= 0.7
    objects = [replace(o, mask=m) for o, m in zip(sample.objects, masks)]
    return replace(sample, image=image, objects=objects)


@dataclass
class Augmentation:
    """Training augmentation (paper defaults). Call with a sample, a generator and the output square side.

    Args:
        backgrounds: source of random backgrounds (None: no background replacement).
        background_prob: probability of replacing the background through the object masks.
        hue, saturation, exposure: HSV jitter limits (see :func:`hsv_jitter`).
        scale_jitter, translate_jitter: similarity limits (see :func:`random_similarity`).
        paste_max: up to this many objects cut from other training images are pasted in (uniform 0…max).
        max_overlap: most of an existing object's visible area a pasted object may cover.
        paste_tries: placements tried per pasted object.
        occluder_max: up to this many occluders (uniform 0…max) drawn over the objects after the
            background replacement (:func:`occlude`; textures from ``backgrounds``); 0: none (the paper).
        occluder_max_cover: most of an object's visible area one occluder may cover.
    """

    backgrounds: BackgroundSource | None = None
    background_prob: float = 1.0
    hue: float = 0.1
    saturation: float = 1.5
    exposure: float = 1.5
    scale_jitter: float = 0.2
    translate_jitter: float = 0.2
    paste_max: int = 0
    max_overlap: float = 0.5
    paste_tries: int = 10
    occluder_max: int = 0
    occluder_max_cover: float = 0.5

    def __call__(
        self,
        sample: Sample,
        rng: np.random.Generator,
        out_size: int,
        donor: Callable[[np.random.Generator], Sample] | None = None,
    ) -> Sample:
        """The augmented sample, squashed to ``out_size`` × ``out_size`` (points, masks and K with it)."""
        if self.paste_max > 0 and donor is not None:
            for _ in range(int(rng.integers(0, self.paste_max + 1))):
                sample = paste_object(sample, donor(rng), rng, self.max_overlap, self.paste_tries) or sample
        size = sample.size
        centroids = np.array([o.points[0] for o in sample.objects]).reshape(-1, 2)
        A = random_similarity(rng, size, centroids, self.scale_jitter, self.translate_jitter)
        replace_bg = self.backgrounds is not None and rng.random() < self.background_prob
        out = warp_sample(sample, squash_matrix(size, (out_size, out_size)) @ A, (out_size, out_size))
        if replace_bg:
            background = self.backgrounds.sample(rng, (out_size, out_size))
            out = replace(out, image=replace_background(out.image, union_mask(out), background))
        if self.occluder_max > 0 and self.backgrounds is not None and out.objects:
            out = occlude(out, rng, self.backgrounds, int(rng.integers(0, self.occluder_max + 1)), self.occluder_max_cover)
        return replace(out, image=hsv_jitter(out.image, rng, self.hue, self.saturation, self.exposure))


def resize_sample(sample: Sample, out_size: int) -> Sample:
    """Evaluation transform: squash to ``out_size`` × ``out_size`` only."""
    return warp_sample(sample, squash_matrix(sample.size, (out_size, out_size)), (out_size, out_size))
