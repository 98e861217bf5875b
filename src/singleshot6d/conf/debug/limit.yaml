# @package _global_
# Two short epochs on a few batches, with checkpoints: checks the whole run incl. the best-model test.
defaults:
  - default

trainer:
  max_epochs: 2
  limit_train_batches: 4
  limit_val_batches: 2
  limit_test_batches: 2
