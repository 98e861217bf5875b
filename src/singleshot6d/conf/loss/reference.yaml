# The released singleshotpose code's loss (singleshot6d.training.loss.RegionLoss.reference): d_th 80 px, no-object
# weight 1, plain sums, anchor box from all 9 points, confidence off while epoch <= 15.
defaults:
  - paper
  - _self_

conf_threshold_px: 80.0
anchor_box_points: all
reduction: sum
pretrain_epochs: 16
weights:
  conf_noobject: 1.0
