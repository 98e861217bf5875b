# checkpoints/last.ckpt (for ckpt_path=last): the latest state, rewritten at the end of every training
# epoch (after that epoch's validation, so it holds its results), whatever val/proj5 did, and every
# every_n_train_steps optimizer steps inside an epoch (null: at epoch ends only), so that a killed run
# loses at most that many steps. Ctrl-C or SIGTERM writes it at the batch where the run stops.
last_checkpoint:
  _target_: singleshot6d.training.resume.ResumableModelCheckpoint  # ModelCheckpoint that keeps the best record on resume
  dirpath: ${paths.output_dir}/checkpoints
  filename: last
  monitor: null
  save_top_k: 1
  enable_version_counter: false
  save_on_train_epoch_end: true
  every_n_train_steps: 100
