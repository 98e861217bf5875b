# @package _global_
# data=bop → the paper's recipe. An alias: train.yaml picks the recipe by the data option's name
# (recipe: ${data}), so every data option needs a recipe file (docs/ARCHITECTURE.md, "The data config").
defaults:
  - paper
