"""Network output to poses and pictures: decoding, the PnP pipeline, overlays."""
