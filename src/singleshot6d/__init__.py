"""singleshot6d: single-shot 6D object pose prediction (Tekin, Sinha, Fua, CVPR 2018)."""

__version__ = "0.1.0"
