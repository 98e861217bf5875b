# LINEMOD in the singleshotpose layout (docs/method.md, "Data layouts"), one model per object (object=cat …):
#   python train.py object=cat data=linemod data.root=/data/LINEMOD
defaults:
  - /base/data@_here_
  - _self_

layout: linemod
root: null  # the LINEMOD folder: <root>/<object>/JPEGImages, labels, mask, <object>.ply, train.txt, test.txt
obj_ids: ${s6d.obj_ids:${objects}}  # BOP obj_id of each object (object.obj_id; null: from the LINEMOD names): the BOP CSV's obj_id and scene_id
train_split: train
val_split: test  # as singleshotpose; val_max_images limits it
test_split: test
val_max_images: null
allow_missing_masks: false  # true: objects without a mask file are used without (no background replacement), their number logged
mesh_views:  # training views rendered from each object's own mesh (docs/data.md, "Views from the dataset's mesh")
  mix: 0.0  # their share of the training images (0: none; 0.5: as many views as photos)
  cache_dir: ${paths.data_dir}/mesh_views  # rendered once, one folder per object, dataset and settings
  seed: 0
  backgrounds: null  # folder of background photos; null: the generator's package photos + textures
loader:
  batch_size: 16
  num_workers: 4
  pin_memory: true
