# Evaluation (docs/metrics.md): singleshot6d.metrics.PoseEvaluator arguments, plus where the GT pose comes from.
proj_threshold_px: 5.0  # 2D projection (key proj5)
add_fractions: [0.1, 0.3, 0.5]  # ADD(-S) < fraction × diameter (keys add10 add30 add50)
max_translation_m: 0.05  # 5cm5deg
max_rotation_deg: 5.0
iou_threshold: 0.5  # silhouette IoU (key iou50)
adds_for_symmetric: true  # ADD-S for symmetric objects (released code: plain ADD)
compute_iou: true
detection_iou: 0.5  # 2D-box IoU for detection AP (multi-object)
fps_warmup_images: 4  # test/fps times the images after these (warm-up: allocator, caches, thread pools)
# GT pose: `dataset` = the layout's R, t where it has them, else PnP of the GT points;
# `pnp` = always PnP of the GT points (the released code)
gt_pose: dataset
