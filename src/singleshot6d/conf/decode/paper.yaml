# Decoding (docs/method.md, singleshot6d.pose.decode.decode arguments) and PnP.
detection_threshold: 0.0  # keep the best cell per class whatever its score (a missing estimate is a failure)
neighbourhood: true  # the supplement's 3×3 score-weighted averaging (released code: off)
neighbourhood_threshold: 0.5  # cells below this score are left out of the average
max_per_class: 1  # >1: several instances per class, by NMS on the 2D boxes
nms_iou: 0.5
nms_candidates: 100
selection: score  # score = σ(conf)·p_c (paper) | released (σ(conf) among cells whose best class is c)
pnp_method: sqpnp_lm  # sqpnp_lm (SQPnP + Levenberg–Marquardt on the reprojection error) | epnp_lm (EPnP + the same LM) | sqpnp (no refinement) | iterative (the released code's SOLVEPNP_ITERATIVE)
