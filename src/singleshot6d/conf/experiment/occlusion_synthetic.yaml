# @package _global_
# The multi-object pipeline on this machine, without real data: the 4 built-in objects rendered
# singly (training, with objects of other images pasted in) and 3 at a time, partly occluding each
# other (validation/test, an Occlusion-style split); a quarter-width 5-anchor network, CPU recipe.
defaults:
  - override /objects: builtin4
  - override /data: synthetic
  - override /model: multi

model:
  width: 0.25
data:
  synthetic:
    multi_object: 3
    num_train: 500
  val_split: test_occlusion
  test_split: test_occlusion
  augment:
    paste_max: 2
tags: [occlusion, multi-object, synthetic]
