# @package _global_
# The CPU demo recipe (docs/method.md, "CPU sizes"): a quarter-width network, bf16 autocast, Adam + cosine decay, short
# confidence pretraining. Sized for ~15 minutes on 2 CPU cores (data sizes in conf/data/synthetic.yaml).
defaults:
  - /model: cpu
  - /optim: adam_cosine
  - /trainer: cpu

trainer:
  max_epochs: 18  # 187 steps each (1500 images, batch 8); why 18: docs/training.md, "Results"
  check_val_every_n_epoch: 2
loss:
  pretrain_epochs: 3  # validation accuracy stays ~0 until the confidence is trained
data:
  # no colour or geometric jitter (backgrounds are still replaced every time): in this short
  # schedule it costs more than it gives (docs/training.md, "Results")
  hue: 0.0
  saturation: 1.0
  exposure: 1.0
  scale_jitter: 0.0
  translate_jitter: 0.0
