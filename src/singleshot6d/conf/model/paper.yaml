# The paper's network (docs/method.md): YOLOv2 / Darknet-19, full width, one anchor, one class per object
# in `objects`. Keys other than `anchors` are singleshot6d.model.YoloPose arguments.
width: 1.0  # channel multiplier (1 = the paper; 0.25 CPU demo; 0.125 tests)
num_anchors: 1
# (w, h) in grid cells per anchor: null = none for 1 anchor / the released Occlusion anchors for 5;
# `auto` = k-means (singleshot6d.model.anchors) over the training set's 2D boxes, computed once at fit start.
anchors: null
bn_momentum: 0.1  # PyTorch convention (the released code's default)
bn_eps: 1.0e-4
leaky_slope: 0.1
# weights to start from (singleshot6d.model.pretrained): darknet .weights (a full model or an ImageNet
# trunk such as darknet19_448.conv.23), a .ckpt of this project (e.g. another object's model: the
# trunk, and the head when the classes match), or `pretrained` (the packaged trunk of this width)
init_weights: null
