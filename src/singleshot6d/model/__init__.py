"""The YOLOv2 pose network and its darknet weight I/O."""
from .darknet import (DarknetHeader, LoadReport, load_darknet_floats, load_darknet_weights, read_header,
                      save_darknet_weights)
from .yolo import DARKNET19_TRUNK_LAYERS, ConvBNLeaky, Reorg, YoloPose, scale_channels

__all__ = [
    "DARKNET19_TRUNK_LAYERS",
    "ConvBNLeaky",
    "DarknetHeader",
    "LoadReport",
    "Reorg",
    "YoloPose",
    "load_darknet_floats",
    "load_darknet_weights",
    "read_header",
    "save_darknet_weights",
    "scale_channels",
]
