# @package _global_
# One chunk of the long pose pretraining of the trunk (docs/training.md, "A pose-pretrained trunk"):
# the ¼-width network on renders of 223 objects (objects/trunk_long.yaml), 20–400 px across in a
# 640-wide frame (log-uniform), cut by the image border (margin 0), the paper's jitter and up to 2
# textured occluders per image. Chunks are run one after another by
# `python -m singleshot6d.benchmarks.trunk next`, each from the last one's weights
# (model.init_weights=…), with its own data seed and camera, at a constant learning rate; the last one
# cools down (optim=adam_cosine).
defaults:
  - override /objects: trunk_long
  - override /data: synthetic
  - override /optim: adam_constant
  - override /data/augment@data.augment: paper

model:
  init_weights: null  # the first chunk starts from scratch; the next ones from the last chunk's weights

data:
  synthetic:
    num_train: 40  # frames per object: 8,920 in all, new ones every chunk (data.synthetic.seed)
    num_test: 2
    pose:
      span_px: [20, 400]  # projected diameter in px of a 640-wide frame
      span_log: true  # as many small objects as large ones
      elevation_deg: [0, 85]
      inplane_deg: 60
      margin: 0.0  # the centroid may reach the border: up to half of the object cut off
  augment:
    occluder_max: 2
  val_max_images: 223  # one test frame of each object
trainer:
  budget_minutes: 120  # one chunk
  max_epochs: 60  # the most; the budget plans the epochs (90–120 min on 2 cores: 16–20 of 1,115 steps)
  check_val_every_n_epoch: 3
loss:
  pretrain_epochs: 5  # λ_conf = 0 for 5/60 of the first chunk's planned epochs, rounded down by the budget (1 of 16 in 90 min); the next chunks: 0
test: false  # the trunk is what is kept; validation follows its progress
tags: [trunk]
