# The paper's loss (docs/method.md). All keys but `weights` and `pretrain_epochs` are
# singleshot6d.training.loss.RegionLoss arguments.
conf_threshold_px: 30.0  # d_th of the confidence function, px of the original image (released code: 80)
conf_sharpness: 2.0  # α
sil_thresh: 0.6  # cells already scoring above this get no no-object penalty
centroid_clamp: [0.0, 0.999]
anchor_box_points: corners  # the 2D box for the anchor choice: corners | all
reduction: image_mean  # image_mean (batch-size independent) | sum (released code)
point_loss: mse  # the paper's squared error per coordinate | smooth_l1 (Huber: ½e²/β below β grid cells, |e| − ½β above)
point_beta: 0.0  # β of smooth_l1, grid cells (0: L1)
# Two-phase schedule: λ_conf = 0 for the first `pretrain_epochs` epochs, then `weights`.
# The paper gives no epoch count; the released code pretrains for 16 (epochs 0…15).
pretrain_epochs: 15
weights:
  point: 1.0  # λ_pt
  conf_object: 5.0  # λ_conf in cells with an object
  conf_noobject: 0.1  # λ_conf elsewhere (released code: 1.0)
  cls: 1.0  # λ_id
