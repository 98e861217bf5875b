# lightning.pytorch.Trainer. `accelerator: auto` takes a GPU when there is one.
_target_: lightning.pytorch.Trainer
default_root_dir: ${paths.output_dir}
max_epochs: 300  # the paper divides the lr by 10 every 100 epochs; it gives no total
min_epochs: 1
accelerator: auto
devices: 1
precision: 32
check_val_every_n_epoch: 1
log_every_n_steps: 10
enable_progress_bar: true
num_sanity_val_steps: 0
gradient_clip_val: null
deterministic: false
benchmark: false
# checkpoints are written atomically: a killed run never leaves a truncated last.ckpt
plugins:
  - _target_: singleshot6d.safety.AtomicCheckpointIO
