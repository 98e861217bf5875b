# @package _global_
# Overfit one batch: the loss must go to ~0 if model, targets and loss agree.
defaults:
  - default

trainer:
  max_epochs: 50
  overfit_batches: 1
