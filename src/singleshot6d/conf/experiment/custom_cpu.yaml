# @package _global_
# Your own object on a CPU (docs/training.md, "Your own object on a CPU"): one object of a LINEMOD-layout
# folder (or a BOP one: data=bop), the CPU recipe (¼-width network, precision by the hardware, Adam + cosine) fitted into
# a 30-minute budget, the paper's jitter, training views rendered from the dataset's own mesh mixed with
# the photos, multi-scale training for objects 30–300 px across in a 640×480 photo:
#   python train.py experiment=custom_cpu object.name=OBJ object.obj_id=1 data.root=ROOT [data.camera=…]
# On a GPU, the paper's recipe instead: python train.py object=custom object.name=OBJ data=linemod data.root=ROOT
defaults:
  - override /object: custom
  - override /data: linemod
  - override /recipe: synthetic
  - override /data/augment@data.augment: paper

data:
  # 640×480 photos at half resolution: a 30–300 px object spans 15–150 px of the network input
  input_size: 320
  train_sizes: [256, 288, 320, 352, 384]
  mesh_views:
    mix: 0.5  # as many views rendered from the mesh as there are photos
  loader:
    batch_size: 8
    num_workers: 1
    pin_memory: false
  val_max_images: 64
trainer:
  budget_minutes: 30
  max_epochs: 200  # the budget plans the epochs; pretraining is the same 1/6 of them
  check_val_every_n_epoch: 5
loss:
  pretrain_epochs: 33
tags: [custom, cpu]
