"""PoseDataModule: batch layout, targets consistent with K/R/t, multi-scale batches, determinism."""
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from singleshot6d.data.augment import resize_sample
from singleshot6d.data.batch import MultiScaleBatchSampler, collate
from singleshot6d.data.datamodule import PoseDataModule
from singleshot6d.geometry import project

SIZE = (160, 120)


def _dm(root, loader=None, **kw):
    args = dict(root=str(root), layout="synthetic", objects=["duck", "drill"],
                synthetic=dict(num_train=4, num_test=2, multi_object=2, image_size=SIZE),
                loader={"batch_size": 3, **(loader or {})}, input_size=64, train_sizes=[64, 96, 128],
                size_period=1, max_objects=4, seed=7)
    args.update(kw)
    dm = PoseDataModule(**args)
    dm.prepare_data()
    dm.setup("fit")
    return dm


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return tmp_path_factory.mktemp("dm") / "synthetic"


def _check_batch(batch, objects, size):
    B = batch["image"].shape[0]
    assert batch["image"].dtype == torch.float32 and batch["image"].shape == (B, 3, size, size)
    assert 0.0 <= batch["image"].min() and batch["image"].max() <= 1.0
    assert batch["targets"].shape == (B, 4, 19) and batch["targets"].dtype == torch.float32
    assert batch["K"].shape == (B, 3, 3) and batch["R"].shape == (B, 4, 3, 3) and batch["t"].shape == (B, 4, 3)
    assert len(batch["meta"]) == B and {"path", "scene_id", "im_id"} <= set(batch["meta"][0])
    for i in range(B):
        W, H = batch["image_size"][i].tolist()
        assert (W, H) == SIZE
        for k in range(4):
            cls = int(batch["targets"][i, k, 0])
            if cls < 0:
                assert torch.isnan(batch["R"][i, k]).all()
                continue
            points = batch["targets"][i, k, 1:].numpy().reshape(9, 2) * [W, H]
            R, t = batch["R"][i, k].numpy(), batch["t"][i, k].numpy()
            expected = project(objects[cls].control_points, batch["K"][i].numpy(), R, t)
            assert np.abs(points - expected).max() < 1e-3  # float32 targets, PnP poses


def test_batches_follow_the_contract(root):
    dm = _dm(root)
    assert sorted(dm.objects) == [0, 1] and dm.num_classes == 2
    assert dm.objects[0].name == "duck" and dm.objects[1].control_points.shape == (9, 3)
    assert len(dm.records["train"]) == 8 and len(dm.records["val"]) == 4
    sizes = []
    for batch in dm.train_dataloader():
        size = batch["image"].shape[-1]
        sizes.append(size)
        assert size in (64, 96, 128)
        _check_batch(batch, dm.objects, size)
    assert len(sizes) == 2  # drop_last: 8 images in batches of 3
    for batch in dm.val_dataloader():
        _check_batch(batch, dm.objects, 64)
    assert dm.box_sizes().shape == (8, 2)


def test_occlusion_split_and_padding(root):
    dm = _dm(root, val_split="test_occlusion", test_split="test_occlusion")
    batch = next(iter(dm.val_dataloader()))
    assert (batch["targets"][:, :, 0] >= 0).sum(1).tolist() == [2, 2]  # two objects per image, rest padded
    assert (batch["targets"][:, 2:, 0] == -1).all()
    _check_batch(batch, dm.objects, 64)


def test_multiscale_sampler_one_size_per_batch_and_period():
    sampler = MultiScaleBatchSampler(50, 4, [320, 352, 384, 416], period=3, seed=1)
    batches = list(sampler)
    assert len(batches) == len(sampler) == 13
    sizes = [{s for _, s, _ in b} for b in batches]
    assert all(len(s) == 1 for s in sizes)
    flat = [s.pop() for s in sizes]
    assert all(flat[i] == flat[i - 1] for i in range(len(flat)) if i % 3)  # changes only every 3 batches
    assert len(set(flat)) > 1
    assert sorted(i for b in batches for i, _, _ in b) == list(range(50))
    assert [b[0][0] for b in MultiScaleBatchSampler(50, 4, [320], seed=1)] == [b[0][0] for b in batches]
    resumed = MultiScaleBatchSampler(50, 4, [320, 352, 384, 416], period=3, seed=1)
    resumed.sampler.set_epoch(2)  # Lightning's hook after a restart
    fresh = MultiScaleBatchSampler(50, 4, [320, 352, 384, 416], period=3, seed=1)
    list(fresh), list(fresh)
    assert list(resumed) == list(fresh) != batches
    with pytest.raises(ValueError, match="multiples of 32"):
        MultiScaleBatchSampler(10, 2, [300])


def test_training_batches_are_augmented_and_pasted_into(root):
    """The datamodule's own training batches: no image is the plain resize of its frame, its own
    objects keep their poses, and objects pasted from other training frames (labels without a pose:
    R is NaN) are in them; validation batches are the plain resize."""
    dm = _dm(root, augment={"paste_max": 2})
    frames = {r.image_path: r for r in dm.records["train"]}
    pasted = 0
    for batch in dm.train_dataloader():
        size = batch["image"].shape[-1]
        for i, meta in enumerate(batch["meta"]):
            frame = frames[meta["path"]].load(masks=False)
            plain = torch.from_numpy(resize_sample(frame, size).image).permute(2, 0, 1) / 255.0
            assert (batch["image"][i] - plain).abs().mean() > 0.05, meta["path"]  # jitter, background
            labelled = batch["targets"][i, :, 0] >= 0
            own = len(frame.objects)
            assert labelled[:own].all() and labelled.sum() >= own
            for k, o in enumerate(frame.objects):
                np.testing.assert_allclose(batch["R"][i, k].numpy(), o.R, atol=1e-12)
            assert torch.isnan(batch["R"][i, own:][labelled[own:]]).all()  # the pasted objects
            pasted += int(labelled[own:].sum())
    assert pasted >= 2
    batch = next(iter(dm.val_dataloader()))
    frames = {r.image_path: r for r in dm.records["val"]}
    for i, meta in enumerate(batch["meta"]):
        plain = resize_sample(frames[meta["path"]].load(masks=False), 64).image
        assert torch.equal((batch["image"][i] * 255).round().byte(), torch.from_numpy(plain).permute(2, 0, 1))


def test_deterministic_by_seed(root):
    first = [next(iter(_dm(root).train_dataloader())) for _ in range(2)]
    for key in ("image", "targets"):
        assert torch.equal(first[0][key], first[1][key])
    other = next(iter(_dm(root, seed=8).train_dataloader()))
    assert not torch.equal(first[0]["targets"], other["targets"])


@pytest.mark.slow
def test_workers_give_the_same_batches(root):
    plain = next(iter(_dm(root).train_dataloader()))
    loader = _dm(root, loader=dict(num_workers=1)).train_dataloader()
    worker = next(iter(loader))
    assert torch.equal(plain["image"], worker["image"]) and torch.equal(plain["targets"], worker["targets"])


def test_errors(root, tmp_path):
    with pytest.raises(ValueError, match="layout"):
        PoseDataModule(layout="kitti")
    with pytest.raises(FileNotFoundError, match="synthesize"):
        PoseDataModule(root=str(tmp_path / "none"), layout="linemod", objects=["ape"]).setup()
    with pytest.raises(ValueError, match="max_objects"):
        dm = _dm(root, max_objects=1, val_split="test_occlusion")
        next(iter(dm.val_dataloader()))
    with pytest.raises(ValueError, match="mixes image sizes"):
        collate([{"image": torch.zeros(3, 32, 32)}, {"image": torch.zeros(3, 64, 64)}])


def _shards(num_items, replicas=2, **kw):
    return [list(MultiScaleBatchSampler(num_items, 4, [320, 352, 384], period=2, seed=3, num_replicas=replicas,
                                        rank=r, **kw)) for r in range(replicas)]


def _indices(batches):
    return [i for b in batches for i, _, _ in b]


def test_sampler_shards_by_rank():
    single = {i: seed for b in MultiScaleBatchSampler(51, 4, [320], seed=3) for i, _, seed in b}
    for kw in (dict(drop_last=True), dict(drop_last=False), dict(pad=False)):
        shards = _shards(51, **kw)
        first, second = (_indices(s) for s in shards)
        if kw.get("pad", True):  # DDP training: the same number of batches on both ranks
            assert len(shards[0]) == len(shards[1])
        # the same size for batch b on every rank; the item seeds those of the single-process sampler
        assert all({s for _, s, _ in a} == {s for _, s, _ in b} and len({s for _, s, _ in a}) == 1
                   for a, b in zip(*shards))
        assert all(seed == single[i] for s in shards for b in s for i, _, seed in b)
        if kw.get("drop_last"):  # 25 items each (one left out), 6 full batches
            assert len(first) == len(second) == 24 and not set(first) & set(second)
        elif kw.get("pad", True):  # 26 each: the order wraps around, one item twice
            assert len(first) == len(second) == 26 and set(first) | set(second) == set(range(51))
            assert len(set(first) & set(second)) == 1
        else:  # evaluation: every item exactly once over the ranks
            assert sorted(first + second) == list(range(51)) and (len(first), len(second)) == (26, 25)
    assert _indices(_shards(50, 1)[0]) == _indices(MultiScaleBatchSampler(50, 4, [320], seed=3))
    epochs = []
    for epoch in (0, 1):
        samplers = [MultiScaleBatchSampler(48, 4, [320], seed=3, num_replicas=2, rank=r) for r in (0, 1)]
        for s in samplers:
            s.sampler.set_epoch(epoch)
        epochs.append([_indices(list(s)) for s in samplers])
        assert sorted(epochs[-1][0] + epochs[-1][1]) == list(range(48))
    assert epochs[0] != epochs[1]
    with pytest.raises(ValueError, match="rank 2 is not in"):
        MultiScaleBatchSampler(10, 2, [320], num_replicas=2, rank=2)
    with pytest.raises(ValueError, match="1 items for 2 ranks"):
        MultiScaleBatchSampler(1, 2, [320], num_replicas=2, rank=0, pad=False)


def test_loaders_shard_by_the_trainers_rank(root):
    dm = _dm(root, loader=dict(batch_size=2), multiscale=False)
    paths = {}
    for rank in (0, 1):
        dm.trainer = SimpleNamespace(world_size=2, global_rank=rank)
        for which in ("train", "val"):
            loader = getattr(dm, f"{which}_dataloader")()
            sampler = loader.batch_sampler
            assert (sampler.num_replicas, sampler.rank, sampler.pad) == (2, rank, which == "train")
            paths[which, rank] = [m["path"] for batch in loader for m in batch["meta"]]
    train = [r.image_path for r in dm.records["train"]]
    assert len(paths["train", 0]) == len(paths["train", 1]) == len(train) // 2 // 2 * 2  # drop_last per rank
    assert not set(paths["train", 0]) & set(paths["train", 1])
    assert sorted(paths["val", 0] + paths["val", 1]) == sorted(r.image_path for r in dm.records["val"])
    dm.trainer = None
    assert dm.train_dataloader().batch_sampler.num_replicas == 1


def test_validation_truncation_is_logged(root, caplog):
    total = len(_dm(root).records["val"])
    with caplog.at_level("INFO", logger="singleshot6d.data.datamodule"):
        dm = _dm(root, val_max_images=2)
    assert len(dm.records["val"]) == 2
    assert any(f"2 of {total} images kept" in r.getMessage() and f"{total - 2} left out" in r.getMessage()
               for r in caplog.records)


def test_test_size_sets_the_val_and_test_input_only(root):
    dm = _dm(root, multiscale=False, test_size=96)
    assert {b["image"].shape[-1] for b in dm.train_dataloader()} == {64}
    assert {b["image"].shape[-1] for b in dm.val_dataloader()} == {96}
    assert {b["image"].shape[-1] for b in dm.test_dataloader()} == {96}
    with pytest.raises(ValueError, match="multiple of 32.*nearest: 672 or 704"):
        PoseDataModule(root=str(root), test_size=688)
