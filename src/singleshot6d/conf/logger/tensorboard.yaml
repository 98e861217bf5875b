# TensorBoard (needs the `tensorboard` package): tensorboard --logdir logs/
defaults:
  - csv

tensorboard:
  _target_: lightning.pytorch.loggers.tensorboard.TensorBoardLogger
  save_dir: ${paths.output_dir}
  name: tensorboard
  version: ""
  default_hp_metric: false
