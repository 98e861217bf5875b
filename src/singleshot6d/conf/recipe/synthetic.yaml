# @package _global_
# The CPU demo recipe: a quarter-width network, precision by the hardware (bf16 autocast where the CPU
# has it), Adam + cosine decay, short confidence pretraining, fitted into a 12-minute training
# budget so that README command 1 takes at most 15 minutes on 2 CPU cores of either kind
# (install, rendering, test and eval: about 1.5 minutes; docs/training.md).
defaults:
  - /model: cpu
  - /optim: adam_cosine
  - /trainer: cpu
  # no colour or geometric jitter (backgrounds are still replaced every time): in this short
  # schedule it costs more than it gives (docs/training.md, "Appendix: how the recipes were chosen")
  - /data/augment@data.augment: none

trainer:
  # the run plans its epochs to fit the budget on this machine (singleshot6d.training.budget); max_epochs and
  # loss.pretrain_epochs give the proportions (pretraining = 1/6 of the run). budget_minutes=null: 30 epochs.
  budget_minutes: 12
  max_epochs: 30
  check_val_every_n_epoch: 1  # the plan ends on a validated epoch: a coarser period wastes the rest
loss:
  pretrain_epochs: 5  # 1/6 of max_epochs: validation accuracy stays ~0 until the confidence is trained
