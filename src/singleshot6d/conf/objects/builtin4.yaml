# @package _global_
# The 4 built-in synthetic objects as the classes of one multi-object model.
defaults:
  - /object@builtin.duck: builtin_duck
  - /object@builtin.drill: builtin_drill
  - /object@builtin.bracket: builtin_bracket
  - /object@builtin.camera: builtin_camera

objects: ${oc.dict.values:builtin}
