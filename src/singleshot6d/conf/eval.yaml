# python eval.py ckpt_path=best|last|<file.ckpt> [data overrides]   (a PoseModule checkpoint)
# python eval.py weights=<file.weights> object=… model=…      (a darknet file: object/model give the architecture)
# A checkpoint brings the data settings of the run that trained it (the datamodule arguments Lightning
# stores in it), so ckpt_path=best reproduces that run's test; data.* overrides still win (e.g.
# data.test_size=544), and data=… (or data_from_checkpoint=false) tests on this config's data instead.
defaults:
  - _self_
  - object: builtin_duck
  - objects: single
  - loss: paper
  - decode: paper
  - evaluation: paper
  - module: default
  - recipe: ${data}
  - data: synthetic
  - logger: csv
  - paths: default
  - hydra: default
  - experiment: null

task_name: eval
tags: [dev]
seed: 12345
# a .ckpt of PoseModule, `best` (the newest best_epoch*.ckpt of a training run: the one its test used)
# or `last` (the newest last.ckpt of a training run)
ckpt_path: null
data_from_checkpoint: true  # the data of the checkpoint's run (see above); false: the data of this config
weights: null  # a darknet .weights file (with object=/objects= and model= for the architecture)
train_task_name: train  # where ckpt_path=best|last look: paths.log_dir/<train_task_name>/
backend: auto  # auto | eager | fast | onnx | onnx_int8: what runs the network (docs/model.md, "Backends"); eager: the training run's float32 test
fast_dtype: auto  # backend=fast: auto | float32 | bfloat16 | float16
threads: null  # CPU threads of onnxruntime (null: its default)
cache_dir: ${paths.log_dir}/cache  # ONNX / int8 models per checkpoint, shared with predict.py
