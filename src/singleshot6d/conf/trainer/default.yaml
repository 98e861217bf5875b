# lightning.pytorch.Trainer. `accelerator: auto` takes a GPU when there is one.
_target_: lightning.pytorch.Trainer
default_root_dir: ${paths.output_dir}
max_epochs: 300  # the paper divides the lr by 10 every 100 epochs; it gives no total
min_epochs: 1
accelerator: auto
devices: 1
# auto: bf16-mixed on a GPU with bf16 or a CPU with native bf16 (AMX, AVX512-BF16), else 32 (bf16 is
# emulated and far slower there, docs/training.md); 32, 16-mixed, bf16-mixed: as given (singleshot6d.core.hardware)
precision: auto
# minutes of training (validations included) to fit the schedule into; null: train for max_epochs
# (singleshot6d.training.budget: max_epochs, the cosine T_max and loss.pretrain_epochs are scaled to fit)
budget_minutes: null
budget_calibration_steps: 30  # timed steps (after 5 untimed) before the plan is made
check_val_every_n_epoch: 1
log_every_n_steps: 10
enable_progress_bar: true
num_sanity_val_steps: 0
gradient_clip_val: null
deterministic: false
benchmark: false
# checkpoints are written atomically: a killed run never leaves a truncated last.ckpt
plugins:
  - _target_: singleshot6d.training.safety.AtomicCheckpointIO
