defaults:
  - model_checkpoint
  - lr_monitor
  - progress_bar
