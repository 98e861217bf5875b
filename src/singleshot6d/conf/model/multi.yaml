# The multi-object network (Occlusion): 5 anchors, 19 + C channels each (C = len(objects)).
defaults:
  - paper
  - _self_

num_anchors: 5
# the released Occlusion model's anchors (docs/method.md), grid cells; `auto` = k-means over the training set
anchors:
  - [1.4820, 2.2412]
  - [2.0501, 3.1265]
  - [2.3946, 4.6891]
  - [3.1018, 3.9910]
  - [3.4879, 5.8851]
