# LINEMOD-Occlusion (multi-object): training on the LINEMOD training images of all `objects` with
# objects of other training images pasted in; validation/test on the Occlusion frames (benchvise folder).
#   python train.py experiment=occlusion data.root=/data/LINEMOD
defaults:
  - linemod
  - _self_

layout: occlusion
val_split: test_occlusion
test_split: test_occlusion
occlusion_folder: benchvise
augment:
  paste_max: 3  # multi-object augmentation: up to this many pasted objects per training image
