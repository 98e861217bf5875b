# @package _global_
# The first stage of the pose-pretrained trunk that model.init_weights=pretrained starts from
# (docs/training.md, "A pose-pretrained trunk"): the CPU recipe on renders of 16 objects (3 built-ins and 13 random
# shapes, objects/trunk.yaml; not the demo's duck), 30–300 px across in a 640-wide frame, the paper's jitter, in a 45-minute
# budget (with the rendering, under an hour on 2 CPU cores). 60 minutes more from this run's last
# checkpoint made the 1.75-hour trunk that experiment=trunk_continue's chunks continued (kept as
# model/weights/trunk_w0.25.continued/start.pt): the commands are in docs/training.md, "A
# pose-pretrained trunk".
defaults:
  - override /objects: trunk
  - override /data: synthetic
  - override /data/augment@data.augment: paper

model:
  init_weights: null  # from scratch: this run makes the packaged trunk

data:
  synthetic:
    num_train: 250  # frames per object: 4,000 in all
    num_test: 8
    pose:
      span_px: [30, 300]  # projected diameter in px of a 640-wide frame: small to large objects
      elevation_deg: [0, 85]
      inplane_deg: 60
  val_max_images: 64
trainer:
  budget_minutes: 45
  max_epochs: 40
  check_val_every_n_epoch: 5
loss:
  pretrain_epochs: 5
test: false  # the trunk is what is kept; its test split is 8 frames per object
tags: [trunk]
