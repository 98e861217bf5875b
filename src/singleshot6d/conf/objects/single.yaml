# @package _global_
# The model's classes: a list of object configs; class index in the model = position in the list.
# A single-object model (the paper's LINEMOD models) has one class: the selected `object`.
objects:
  - ${object}
