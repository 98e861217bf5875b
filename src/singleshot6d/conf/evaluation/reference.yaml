# Evaluation as the released code did it: plain ADD for eggbox and glue, GT pose by PnP of the GT points.
defaults:
  - paper
  - _self_

adds_for_symmetric: false
gt_pose: pnp
