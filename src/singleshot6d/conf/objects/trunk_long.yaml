# @package _global_
# The classes of the long trunk pretraining (experiment=trunk_long, docs/training.md): 3 named built-ins
# and the random built-ins of trunk_shapes (singleshot6d.data.meshes: shape_<n> boxes with parts,
# form_<n> flat, long, round, symmetric and thin forms), one class each: 223 by default. Not the duck
# (the demo is tested on it) and nothing of the held-out benchmark set (docs/data.md).
defaults:
  - /object@trunk_objects.drill: builtin_drill
  - /object@trunk_objects.bracket: builtin_bracket
  - /object@trunk_objects.camera: builtin_camera

trunk_shapes: {shape: 60, form: 160}  # {family: count}: shape_0 … shape_59, form_0 … form_159
objects: ${s6d.with_shapes:${oc.dict.values:trunk_objects},${trunk_shapes}}
