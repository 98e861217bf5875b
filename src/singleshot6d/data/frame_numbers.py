"""Frame numbers and random streams of the synthetic splits (:func:`.synthesize.synthesize`).

Each split numbers its frames from its own start — training from 0 (``000000.jpg`` …), test from
:data:`TEST_FIRST_FRAME` (``500000.jpg`` …), the multi-object frames from :data:`OCCLUSION_FIRST_FRAME`
(``800000.jpg`` …) — and draws its frame ``j`` from a generator of ``j`` and its own stream, so a
split's images do not depend on the sizes of the other splits: datasets that differ only in
``num_train`` have the same test images. The number is the file stem in the LINEMOD layout (one folder per object
holds all its splits) and the ``im_id`` in the BOP layout.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from singleshot6d.core.errors import ConfigError

#: Frame number of the first test frame of each object; the training frames are numbered from 0, so an
#: object has at most this many training frames.
TEST_FIRST_FRAME = 500_000
#: Frame number of the first multi-object frame (they share the first object's folder with its
#: training and test frames); at most ``OCCLUSION_FIRST_FRAME - TEST_FIRST_FRAME`` test frames per object.
OCCLUSION_FIRST_FRAME = 800_000
#: One past the last frame number (file stems have six digits).
FRAME_NUMBER_END = 1_000_000


@dataclass(frozen=True)
class SplitFrames:
    """Frame numbers and random stream of one split. Its frame ``j`` (0, 1, …) is numbered
    ``first + j`` (file stem ``f"{first + j:06d}"``, BOP ``im_id``) and drawn from
    ``np.random.default_rng([seed, stream, cls, j])`` (multi-object frames: ``[seed, stream, j]``), so
    it does not depend on how many frames the other splits have."""

    count_name: str  # the argument of :func:`.synthesize.synthesize` that gives the split's frame count
    first: int
    end: int  # one past the split's last frame number
    stream: int

    def numbers(self, count: int) -> range:
        """The frame numbers of ``count`` frames; a ConfigError when they run past :attr:`end`."""
        if count > self.end - self.first:
            raise ConfigError(f"{self.count_name}={count} is too many: these frames are numbered "
                              f"{self.first:06d}–{self.end - 1:06d}, at most {self.end - self.first} of them")
        return range(self.first, self.first + count)

    def generator(self, seed: int, index: int, *key: int) -> np.random.Generator:
        """The generator of the split's frame ``index`` (0-based), ``key``: the object's class index or nothing."""
        return np.random.default_rng([seed, self.stream, *key, index])


#: The single-object training frames of each object.
TRAIN_FRAMES = SplitFrames("num_train", 0, TEST_FIRST_FRAME, stream=0)
#: The single-object test frames of each object.
TEST_FRAMES = SplitFrames("num_test", TEST_FIRST_FRAME, OCCLUSION_FIRST_FRAME, stream=2)
#: The multi-object (Occlusion-style) frames (stream 1, which drew them in manifest format 1, is not used).
OCCLUSION_FRAMES = SplitFrames("num_occlusion", OCCLUSION_FIRST_FRAME, FRAME_NUMBER_END, stream=3)
