# @package _global_
# Several objects of your own in one model on a CPU (docs/training.md, "Several objects of your own in
# one model"): the recipe of experiment=custom_cpu (¼-width network from the packaged trunk, precision
# by the hardware, Adam + cosine in a 30-minute budget, multi-scale, the paper's jitter, views rendered
# from each mesh) with the 5-anchor multi-object head and objects of the other folders pasted into
# every training image. Validation and test on every object's test split; on an Occlusion-style split
# of the first object's folder (labels_occlusion/, test_occlusion.txt) with
# data.val_split=test_occlusion data.test_split=test_occlusion.
#   python train.py experiment=custom_multi_cpu 'custom_objects=[mug,drill,box]' data.root=ROOT [data.camera=…]
defaults:
  - custom_cpu
  - override /objects: custom
  - override /object: null
  - override /model: multi

model:
  width: 0.25
  init_weights: pretrained
data:
  occlusion_folder: ${objects.0.name}  # where an Occlusion-style split lives
  augment:
    paste_max: 2  # up to 2 objects of other training images pasted into each one
tags: [custom, multi-object, cpu]
