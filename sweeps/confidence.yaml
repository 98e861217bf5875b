# The confidence function's distance threshold d_th: the paper's 30 px against the released code's 80 px.
#   python train.py -m -cd sweeps -cn confidence [overrides]
# → logs/train/multiruns/<time>/confidence.md (one row per d_th); wandb groups the two runs.
defaults:
  - train
  - _self_

hydra:
  sweeper:
    params:
      loss.conf_threshold_px: 30,80
  callbacks:
    gather:
      _target_: singleshot6d.tasks.sweeps.GatherMetrics
      columns: [val/proj5_best, test/proj5, test/add10, test/5cm5deg, test/iou50, test/proj_auc,
                test/proj_err_median_px, test/add_err_median_mm]
      name: confidence
