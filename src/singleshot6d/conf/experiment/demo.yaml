# @package _global_
# The CPU demo (also what `python train.py` does): synthetic data of a built-in object, quarter-width
# network, precision by the hardware, Adam + cosine, a 12-minute budget
# (recipe/synthetic.yaml). python train.py experiment=demo object=builtin_drill
defaults:
  - override /data: synthetic

tags: [demo]
