defaults:
  - model_checkpoint  # first: trainer.checkpoint_callback, the best checkpoint that train() tests
  - last_checkpoint
  - lr_monitor
  - progress_bar
