"""Items and batches: the multi-scale batch sampler, the dataset of reader records, one item's tensors
(:func:`to_item`, the layout of docs/ARCHITECTURE.md), :func:`collate`, and :func:`preprocess` (images
→ network input, the evaluation transform).

Reproducibility: the batch sampler (main process) draws, from ``seed`` and the epoch number, the
order, each batch's input size and one seed per item; the item's augmentation uses only that seed.
So the batches do not depend on the number of workers.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from singleshot6d.data.augment import Augmentation, resize_sample, squash_matrix
from singleshot6d.data.sample import FrameRecord, Sample
from singleshot6d.model.head import LABEL_CLASS, LABEL_COLUMNS, LABEL_POINTS
from singleshot6d.model.yolo import check_input_size


def replicas(num_replicas: int | None = None, rank: int | None = None) -> tuple[int, int]:
    """(num_replicas, rank): the given values, else ``torch.distributed``'s when it is initialised,
    else (1, 0); ValueError unless 0 <= rank < num_replicas."""
    initialised = torch.distributed.is_available() and torch.distributed.is_initialized()
    if num_replicas is None:
        num_replicas = torch.distributed.get_world_size() if initialised else 1
    if rank is None:
        rank = torch.distributed.get_rank() if initialised else 0
    if num_replicas < 1 or not 0 <= rank < num_replicas:
        raise ValueError(f"rank {rank} is not in [0, num_replicas={num_replicas})")
    return int(num_replicas), int(rank)


class MultiScaleBatchSampler(Sampler):
    """Batches of ``(index, size, item_seed)``: one input ``size`` per batch, drawn from ``sizes`` and
    kept for ``period`` batches; order (if ``shuffle``), sizes and item seeds come from
    ``default_rng([seed, epoch])``. The epoch counts calls of ``__iter__`` and is set by
    :meth:`set_epoch`, which Lightning calls every epoch (through ``.sampler``), so a resumed run
    sees the same batches as an uninterrupted one; :meth:`resume_at` makes a run resumed inside an
    epoch continue that epoch's batches where it stopped.

    Distributed (DDP): every rank draws the same order, sizes and item seeds and takes its share
    ``order[rank::num_replicas]``, so the ranks' items are disjoint and batch ``b`` has the same size
    on every rank. ``num_replicas`` / ``rank`` default to ``torch.distributed``'s when it is
    initialised, else 1 / 0 (then the batches are those of the plain sampler). ``pad`` (training)
    gives every rank the same number of items, hence of batches, as DDP's gradient all-reduce needs:
    with ``drop_last`` the last ``num_items % num_replicas`` items of the order are left out, without
    it the order is wrapped around (a few items seen twice). ``pad=False`` (evaluation) sees every
    item exactly once over all ranks; the ranks' counts may then differ by one item (and so their
    batch counts: no collective operation per evaluation step), and every rank needs one item.
    """

    def __init__(self, num_items: int, batch_size: int, sizes: Sequence[int], period: int = 10,
                 shuffle: bool = True, drop_last: bool = False, seed: int = 0,
                 num_replicas: int | None = None, rank: int | None = None, pad: bool = True):
        if num_items <= 0:
            raise ValueError("the dataset is empty")
        if any(int(s) % 32 for s in sizes):
            raise ValueError(f"input sizes must be multiples of 32, got {list(sizes)}")
        num_replicas, rank = replicas(num_replicas, rank)
        if not pad and num_items < num_replicas:
            raise ValueError(f"{num_items} items for {num_replicas} ranks: every rank needs at least one "
                             f"(DDP's first evaluation forward syncs buffers on all ranks)")
        self.num_items, self.batch_size = num_items, batch_size
        self.sizes, self.period = [int(s) for s in sizes], max(1, int(period))
        self.shuffle, self.drop_last, self.seed = shuffle, drop_last, seed
        self.num_replicas, self.rank, self.pad = int(num_replicas), int(rank), pad
        self.epoch = 0
        self._skip = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def resume_at(self, batches: int) -> None:
        """The next iteration leaves out its first ``batches`` batches (those a resumed run already
        trained on); order, sizes and item seeds of the rest are those of the whole epoch."""
        self._skip = int(batches)

    @property
    def sampler(self) -> "MultiScaleBatchSampler":
        """Itself: Lightning calls ``batch_sampler.sampler.set_epoch(epoch)``."""
        return self

    @property
    def num_rank_items(self) -> int:
        """Items this rank draws per epoch."""
        if not self.pad:
            return len(range(self.rank, self.num_items, self.num_replicas))
        if self.drop_last:
            return self.num_items // self.num_replicas
        return -(-self.num_items // self.num_replicas)

    def __len__(self) -> int:
        full, rest = divmod(self.num_rank_items, self.batch_size)
        return full + (0 if self.drop_last or rest == 0 else 1)

    def __iter__(self):
        rng = np.random.default_rng([self.seed, self.epoch])
        self.epoch += 1
        order = rng.permutation(self.num_items) if self.shuffle else np.arange(self.num_items)
        item_seeds = rng.integers(0, 2**63 - 1, size=self.num_items)
        wrapped = np.resize(order, max(self.num_items, self.num_rank_items * self.num_replicas))
        mine = wrapped[self.rank :: self.num_replicas][: self.num_rank_items]
        size, skip, self._skip = self.sizes[0], self._skip, 0
        for b in range(len(self)):
            if b % self.period == 0:
                size = self.sizes[int(rng.integers(len(self.sizes)))]
            if b < skip:
                continue
            idx = mine[b * self.batch_size : (b + 1) * self.batch_size]
            yield [(int(i), size, int(item_seeds[i])) for i in idx]


class RecordDataset(Dataset):
    """Items (dicts, see :func:`collate`) of a list of :class:`FrameRecord`.

    Indexed by ``(index, size, item_seed)`` (from :class:`MultiScaleBatchSampler`) or by an int
    (size ``default_size``, seed = index). ``augmentation`` None gives the plain resize.
    """

    def __init__(self, records: list[FrameRecord], default_size: int = 416, max_objects: int = 50,
                 augmentation: Augmentation | None = None, donors: list[FrameRecord] | None = None):
        self.records = records
        self.default_size = default_size
        self.max_objects = max_objects
        self.augmentation = augmentation
        self.donors = donors or []
        self.load_masks = augmentation is not None and (
            augmentation.backgrounds is not None or augmentation.paste_max > 0
        )

    def __len__(self) -> int:
        return len(self.records)

    def _donor(self, rng: np.random.Generator) -> Sample:
        return self.donors[int(rng.integers(len(self.donors)))].load(masks=True)

    def __getitem__(self, key) -> dict:
        index, size, item_seed = key if isinstance(key, tuple) else (key, self.default_size, key)
        record = self.records[index]
        sample = record.load(masks=self.load_masks)
        if len(sample.objects) > self.max_objects:
            raise ValueError(f"{record.image_path}: {len(sample.objects)} objects, more than max_objects={self.max_objects}")
        original = sample.size
        if self.augmentation is None:
            out = resize_sample(sample, size)
        else:
            rng = np.random.default_rng(item_seed)
            out = self.augmentation(sample, rng, size, self._donor if self.donors else None)
        return to_item(out, original, self.max_objects)


def to_item(sample: Sample, original_size: tuple[int, int], max_objects: int) -> dict:
    """Batch entry of a sample squashed to (S,S): points normalised in the (virtual) original frame.

    The squashed sample's points p_s relate to that frame by the inverse squash; K is brought back too.
    """
    S = sample.image.shape[0]
    unsquash = np.linalg.inv(squash_matrix(original_size, (S, S)))
    width, height = original_size
    targets = np.zeros((max_objects, LABEL_COLUMNS), dtype=np.float32)
    targets[:, LABEL_CLASS] = -1
    R = np.full((max_objects, 3, 3), np.nan)
    t = np.full((max_objects, 3), np.nan)
    for k, o in enumerate(sample.objects):
        frame = o.points @ unsquash[:2, :2].T + unsquash[:2, 2]
        targets[k, LABEL_CLASS] = o.cls
        targets[k, LABEL_POINTS] = (frame / np.array([width, height])).reshape(-1)
        if o.R is not None and o.t is not None:
            R[k], t[k] = o.R, o.t
    image = torch.from_numpy(np.multiply(sample.image, np.float32(1 / 255), dtype=np.float32)).permute(2, 0, 1)
    return {
        "image": image,
        "targets": torch.from_numpy(targets),
        "K": torch.from_numpy(unsquash @ sample.K),
        "image_size": torch.tensor([width, height]),
        "R": torch.from_numpy(R),
        "t": torch.from_numpy(t),
        "meta": {"path": sample.path, "scene_id": sample.scene_id, "im_id": sample.im_id},
    }


def preprocess(images: Sequence[np.ndarray], input_size: int) -> torch.Tensor:
    """uint8 (H,W,3) RGB images (any sizes) → float32 tensor (B,3,S,S) in [0,1], each squashed (not
    letterboxed) to ``S = input_size``.

    This is the evaluation transform itself (:func:`singleshot6d.data.augment.resize_sample` then
    :func:`to_item`), so predict and int8 calibration show the network exactly what validation showed it.
    """
    check_input_size(input_size)
    tensors = []
    for image in images:
        sample = Sample(image=np.ascontiguousarray(image), K=np.eye(3), objects=[])
        tensors.append(to_item(resize_sample(sample, int(input_size)), sample.size, 1)["image"])
    return torch.stack(tensors)


def collate(items: list[dict]) -> dict:
    """Stack items into the batch of docs/ARCHITECTURE.md (``meta`` stays a list of dicts)."""
    sizes = {tuple(i["image"].shape) for i in items}
    if len(sizes) != 1:
        raise ValueError(f"a batch mixes image sizes {sorted(sizes)}")
    batch = {k: torch.stack([i[k] for i in items]) for k in ("image", "targets", "K", "image_size", "R", "t")}
    batch["meta"] = [i["meta"] for i in items]
    return batch


def seed_worker(worker_id: int) -> None:
    """DataLoader ``worker_init_fn``: numpy's global RNG from torch's per-worker seed (the pipeline
    itself uses only the per-item seeds; torch already runs one thread per worker).

    OpenCV's thread pool must not be touched in a forked worker (``cv2.setNumThreads`` there can
    deadlock); :meth:`PoseDataModule._loader` sets one OpenCV thread in the parent before forking.
    """
    np.random.seed(torch.initial_seed() % 2**32)
