# python eval.py ckpt_path=<file.ckpt> [data overrides]      (a PoseModule checkpoint)
# python eval.py weights=<file.weights> object=… model=…      (a darknet file: object/model give the architecture)
# The data overrides must name the data the model is to be tested on (the same as in training to
# reproduce its test metrics), e.g. data.test_size=544.
defaults:
  - _self_
  - object: builtin_duck
  - objects: single
  - data: synthetic
  - loss: paper
  - decode: paper
  - evaluation: paper
  - module: default
  - recipe: ${data}
  - logger: csv
  - paths: default
  - hydra: default
  - experiment: null

task_name: eval
tags: [dev]
seed: 12345
ckpt_path: null  # a .ckpt of PoseModule, or `last` (the newest last.ckpt of a training run)
weights: null  # a darknet .weights file (with object=/objects= and model= for the architecture)
train_task_name: train  # where ckpt_path=last looks: paths.log_dir/<train_task_name>/
