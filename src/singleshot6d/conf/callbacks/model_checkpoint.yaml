# The best model by val/proj5 (2D projection accuracy at 5 px), ties broken by the whole accuracy curve
# (val/proj5_rank = proj5 + proj_auc/10⁴: on a small validation set proj5 often ties at low values).
# last.ckpt is last_checkpoint's: with a monitor, Lightning's save_last rewrites last.ckpt only when the
# monitored value improves, so on a plateau it would stay at the best epoch and ckpt_path=last would
# resume from there.
model_checkpoint:
  _target_: singleshot6d.training.resume.ResumableModelCheckpoint  # ModelCheckpoint that keeps the best record on resume
  dirpath: ${paths.output_dir}/checkpoints
  filename: "best_epoch{epoch:03d}"
  monitor: val/proj5_rank
  mode: max
  save_top_k: 1
  save_last: false
  auto_insert_metric_name: false
  save_on_train_epoch_end: false
