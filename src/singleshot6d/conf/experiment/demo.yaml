# @package _global_
# The CPU demo (also what `python train.py` does): synthetic data of a built-in object, quarter-width
# network, bf16, Adam + cosine (recipe/synthetic.yaml). python train.py experiment=demo object=builtin_drill
defaults:
  - override /data: synthetic

tags: [demo]
