# @package _global_
# The classes of the pose-pretrained trunk's training (experiment=trunk): 3 named built-ins and 13
# random shapes shape_0 … shape_12 (singleshot6d.data.meshes.random_shape_parts), one class each. Not the
# duck: the demo (python train.py) starts from this trunk and is tested on the duck.
defaults:
  - /object@trunk_objects.drill: builtin_drill
  - /object@trunk_objects.bracket: builtin_bracket
  - /object@trunk_objects.camera: builtin_camera

trunk_objects:
  shape_0: {name: shape_0, obj_id: 0, diameter: null, symmetric: false, mesh: null}
  shape_1: {name: shape_1, obj_id: 0, diameter: null, symmetric: false, mesh: null}
  shape_2: {name: shape_2, obj_id: 0, diameter: null, symmetric: false, mesh: null}
  shape_3: {name: shape_3, obj_id: 0, diameter: null, symmetric: false, mesh: null}
  shape_4: {name: shape_4, obj_id: 0, diameter: null, symmetric: false, mesh: null}
  shape_5: {name: shape_5, obj_id: 0, diameter: null, symmetric: false, mesh: null}
  shape_6: {name: shape_6, obj_id: 0, diameter: null, symmetric: false, mesh: null}
  shape_7: {name: shape_7, obj_id: 0, diameter: null, symmetric: false, mesh: null}
  shape_8: {name: shape_8, obj_id: 0, diameter: null, symmetric: false, mesh: null}
  shape_9: {name: shape_9, obj_id: 0, diameter: null, symmetric: false, mesh: null}
  shape_10: {name: shape_10, obj_id: 0, diameter: null, symmetric: false, mesh: null}
  shape_11: {name: shape_11, obj_id: 0, diameter: null, symmetric: false, mesh: null}
  shape_12: {name: shape_12, obj_id: 0, diameter: null, symmetric: false, mesh: null}
objects: ${oc.dict.values:trunk_objects}
