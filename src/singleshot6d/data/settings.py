"""The grouped arguments of :class:`~singleshot6d.data.datamodule.PoseDataModule`: ``data.synthetic``,
``data.augment``, ``data.loader`` and ``data.mesh_views`` (docs/data.md). Each group is a small dataclass built from the
config's mapping by :func:`group`; a key it does not have is an error naming the nearest one.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any, TypeVar

import numpy as np

from singleshot6d.data.augment import Augmentation
from singleshot6d.data.backgrounds import BackgroundSource
from singleshot6d.data.poses import pose_ranges
from singleshot6d.core.errors import ConfigError, check_keys

T = TypeVar("T")


class _Group:
    """A settings group: its keys and how it is made from a mapping of them (checked by :func:`group`)."""

    @classmethod
    def keys(cls) -> list[str]:
        return [f.name for f in fields(cls)]

    @classmethod
    def from_mapping(cls, values: dict):
        return cls(**values)


@dataclass(frozen=True)
class SyntheticSettings(_Group):
    """``data.synthetic``: what :func:`singleshot6d.data.synthesize.ensure_synthetic` renders (the cache is
    reused only with identical settings). ``num_train``, ``num_test``: frames per object;
    ``multi_object`` > 0 also renders an Occlusion-style split with that many objects per frame;
    ``meshes``: {name: mesh file} for objects that are not built in, ``mesh_scale`` its unit → metres;
    ``image_size``: (width, height) px of the rendered images; ``backgrounds``: a folder of background
    photos (None: package photos + procedural textures); ``pose``: the
    :class:`~singleshot6d.data.poses.PoseRanges` fields (None: their defaults); ``camera``:
    ``[fx, fy, cx, cy]`` px of the rendered images (None: LINEMOD's camera scaled to ``image_size``)."""

    num_train: int = 1500
    num_test: int = 200
    seed: int = 0
    multi_object: int = 0
    meshes: dict[str, str] | None = None
    mesh_scale: float = 1.0
    image_size: tuple[int, int] = (640, 480)
    backgrounds: str | None = None
    pose: dict | None = None
    camera: tuple[float, float, float, float] | None = None

    def __post_init__(self):
        if self.camera is not None and len(self.camera) != 4:
            raise ConfigError(f"data.synthetic.camera is [fx, fy, cx, cy] (px), got {list(self.camera)}")

    def ensure_arguments(self, objects: list[str]) -> dict:
        """The keyword arguments of ``ensure_synthetic`` for these object names."""
        K = None
        if self.camera is not None:
            fx, fy, cx, cy = (float(v) for v in self.camera)
            K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        return dict(objects=list(objects), num_train=self.num_train, num_test=self.num_test, seed=self.seed,
                    multi_object=self.multi_object, image_size=tuple(self.image_size),
                    backgrounds=self.backgrounds, meshes=dict(self.meshes) if self.meshes else None,
                    mesh_scale=self.mesh_scale, pose_ranges=pose_ranges(self.pose), camera=K)


@dataclass(frozen=True)
class AugmentSettings(_Group):
    """``data.augment``: ``enabled`` (False: the plain resize), ``background_dir`` (the photos of the
    masked background replacement, e.g. VOC JPEGImages; None: package photos + procedural textures) and
    the keyword arguments of :class:`~singleshot6d.data.augment.Augmentation` (``background_prob``, the
    jitter, ``paste_max``, ``max_overlap`` …; its defaults are the paper's), kept in ``augmentation``."""

    enabled: bool = True
    background_dir: str | None = None
    augmentation: Augmentation = field(default_factory=Augmentation)

    @classmethod
    def keys(cls) -> list[str]:
        return ["enabled", "background_dir", *(f.name for f in fields(Augmentation) if f.name != "backgrounds")]

    @classmethod
    def from_mapping(cls, values: dict) -> "AugmentSettings":
        own = {key: values.pop(key) for key in ("enabled", "background_dir") if key in values}
        return cls(**own, augmentation=Augmentation(**values))

    def build(self, seed: int) -> Augmentation | None:
        """The augmentation (None when disabled), its backgrounds drawn from ``seed``."""
        if not self.enabled:
            return None
        if self.augmentation.background_prob <= 0 and self.augmentation.occluder_max <= 0:
            return self.augmentation
        return replace(self.augmentation, backgrounds=BackgroundSource(self.background_dir, seed=seed))


@dataclass(frozen=True)
class LoaderSettings(_Group):
    """``data.loader``: the DataLoader's ``batch_size``, ``num_workers`` and ``pin_memory`` (used only
    with CUDA)."""

    batch_size: int = 8
    num_workers: int = 0
    pin_memory: bool = False

    def __post_init__(self):
        if self.batch_size < 1 or self.num_workers < 0:
            raise ConfigError(f"data.loader needs batch_size >= 1 and num_workers >= 0; got batch_size="
                              f"{self.batch_size}, num_workers={self.num_workers}")


@dataclass(frozen=True)
class MeshViewSettings(_Group):
    """``data.mesh_views``: training views rendered from the dataset's own mesh, mixed with its photos
    (:mod:`singleshot6d.data.mesh_views`; LINEMOD and BOP layouts). ``mix``: their share of the training
    images (0: none; 0.5: as many views as photos); ``cache_dir``: where they are rendered once (one
    folder per object, dataset and settings); ``seed``: the renders' seed; ``backgrounds``: a folder of
    background photos (None: the generator's package photos and textures)."""

    mix: float = 0.0
    cache_dir: str = "data/mesh_views"
    seed: int = 0
    backgrounds: str | None = None

    def __post_init__(self):
        if not 0.0 <= self.mix < 1.0:
            raise ConfigError(f"data.mesh_views.mix is the share of rendered views in the training set, in [0, 1); "
                              f"got {self.mix}")


def group(cls: type[T], values: Mapping[str, Any] | T | None, what: str) -> T:
    """``cls`` from the mapping ``values`` (None: the defaults; an instance is returned as is);
    :class:`~singleshot6d.core.errors.ConfigError` for a value that is no mapping or a key ``cls`` lacks,
    named as ``what``.KEY."""
    if values is None:
        return cls()
    if isinstance(values, cls):
        return values
    if not isinstance(values, Mapping):
        raise ConfigError(f"{what} must be a mapping of {', '.join(cls.keys())}, got {values!r}")
    check_keys(values, cls.keys(), what)
    return cls.from_mapping(dict(values))
