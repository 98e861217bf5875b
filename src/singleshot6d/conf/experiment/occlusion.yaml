# @package _global_
# The Occlusion multi-object recipe: 13 classes (LINEMOD order), 5 anchors (the released ones;
# model.anchors=auto for k-means), training images with objects of other images pasted in.
#   python train.py experiment=occlusion data.root=/data/LINEMOD
# Without real data, see experiment=occlusion_synthetic (the same pipeline on the built-in objects).
defaults:
  - override /objects: linemod13
  - override /data: occlusion

tags: [occlusion, multi-object, paper]
