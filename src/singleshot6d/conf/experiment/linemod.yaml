# @package _global_
# The paper's LINEMOD recipe for one object (singleshotpose layout, docs/method.md, "Data layouts"):
#   python train.py experiment=linemod object=cat data.root=/data/LINEMOD model.init_weights=/data/darknet19_448.conv.23
defaults:
  - override /object: ape
  - override /data: linemod

tags: [linemod, paper]
