# A BOP dataset (docs/method.md, "BOP layout"): lm, lmo, train_pbr or your own.
#   python train.py object=cat data=bop data.root=/data/lm
#   python train.py object=custom object.name=part object.obj_id=3 data=bop data.root=/data/mine
defaults:
  - linemod
  - _self_

layout: bop
train_split: train
val_split: test
test_split: test
