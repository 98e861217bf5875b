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
# a .ckpt of PoseModule, a run folder (its best checkpoint), `best` (the newest best_epoch*.ckpt of a
# run: the one its test used) or `last` (the newest last.ckpt); the log names the run picked
ckpt_path: null
data_from_checkpoint: true  # the data of the checkpoint's run (see above); false: the data of this config
weights: null  # a darknet .weights file (with object=/objects= and model= for the architecture)
train_task_name: null  # ckpt_path=best|last: the newest run under paths.log_dir (train, debug, multirun jobs); a name: under paths.log_dir/<name>/ only
backend: auto  # auto | eager | fast | onnx | onnx_int8: what runs the network (docs/model.md, "Backends"); eager: the training run's own test (its precision: trainer.precision=auto decides the same way on the same machine)
fast_dtype: auto  # backend=fast: auto | float32 | bfloat16 | float16
threads: null  # CPU threads of onnxruntime (null: its default)
cache_dir: ${paths.log_dir}/cache  # ONNX / int8 models per checkpoint, shared with predict.py
