# python train.py [group=option ...] [key=value ...]   (see docs/training.md)
# The default: the CPU demo on the built-in synthetic object (generated once, cached under data/).
defaults:
  - _self_
  - object: builtin_duck
  - objects: single  # single: the one `object`; linemod13: the 13 LINEMOD classes; custom: custom_objects=[a,b,…]
  - loss: paper  # paper | reference
  - decode: paper  # paper | reference
  - evaluation: paper  # paper | reference
  - module: default
  # the training recipe (model/, optim/, trainer/, data/augment/ and schedule values) follows the data:
  # synthetic → the CPU demo; linemod, occlusion, bop → the paper's recipe. Choose one with recipe=…
  # (before data: a data config's own augment keys, e.g. occlusion's paste_max, win)
  - recipe: ${data}
  - data: synthetic  # synthetic | linemod | occlusion | bop
  - callbacks: default
  - logger: wandb  # wandb (offline) + csv | csv | tensorboard | all; no logger: ~logger
  - paths: default
  - hydra: default
  - experiment: null  # linemod | occlusion | demo
  - debug: null  # fast_dev_run | limit | overfit | default

task_name: train
tags: [dev]
seed: 12345
train: true
test: true  # test the best checkpoint after training
# resume: a .ckpt file, a run folder (its last.ckpt), or `last` = the newest last.ckpt of an earlier
# run with this object, model and data under paths.log_dir (train or debug; multirun jobs only by
# folder); the resumed run writes into its own new run directory
ckpt_path: null
# the value main() returns (for hparams sweeps): a key of metrics.json
optimized_metric: val/proj5_best
