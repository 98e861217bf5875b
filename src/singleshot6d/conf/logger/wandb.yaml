# Weights & Biases, OFFLINE by default: no account and no network needed; the run is stored under
# <run dir>/wandb/ and can be uploaded later with `wandb sync <run dir>/wandb/offline-run-*`.
# Live: logger.wandb.offline=false (after `wandb login`).
defaults:
  - csv

wandb:
  _target_: lightning.pytorch.loggers.wandb.WandbLogger
  project: singleshot6d
  name: null  # null: the run directory's name
  save_dir: ${paths.output_dir}
  offline: true
  group: null  # null: a multirun's jobs share the sweep directory's name as group
  job_type: ${task_name}
  tags: ${tags}
  log_model: false
