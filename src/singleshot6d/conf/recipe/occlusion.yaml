# @package _global_
# Multi-object data: the paper's recipe (recipe/paper.yaml) with the 5-anchor multi-object network.
defaults:
  - /model: multi
  - /optim: sgd
  - /trainer: default
  - /data/augment@data.augment: paper
