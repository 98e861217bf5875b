# The best model by val/proj5 (2D projection accuracy at 5 px) and last.ckpt (for ckpt_path=last).
model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: "best_epoch{epoch:03d}"
  monitor: val/proj5
  mode: max
  save_top_k: 1
  save_last: true
  auto_insert_metric_name: false
  save_on_train_epoch_end: false
