# @package _global_
# Real data: the paper's recipe.
defaults:
  - paper
