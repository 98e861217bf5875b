"""Datasets: LINEMOD / Occlusion / BOP readers, the synthetic generator, augmentation, the DataModule."""
from singleshot6d.data.sample import FrameRecord, ObjectAnnotation, ObjectRecord, Sample

__all__ = ["FrameRecord", "ObjectAnnotation", "ObjectRecord", "Sample"]
