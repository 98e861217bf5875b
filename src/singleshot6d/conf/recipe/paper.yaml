# @package _global_
# The paper's training recipe (docs/method.md): full-width network (start it from an ImageNet Darknet-19
# trunk with model.init_weights=…/darknet19_448.conv.23), SGD lr 1e-3 ÷10 every 100 epochs,
# confidence loss off for loss.pretrain_epochs, the paper's augmentation, float32, a GPU when there is one.
defaults:
  - /model: paper
  - /optim: sgd
  - /trainer: default
  - /data/augment@data.augment: paper
