# @package _global_
# One training, validation and test batch: checks that everything runs (nothing is saved).
defaults:
  - default

trainer:
  fast_dev_run: true
