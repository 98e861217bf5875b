# @package _global_
# Objects of your own as the classes of one model: their folders under data.root (LINEMOD layout, e.g.
# as `singleshot6d label` writes them), experiment=custom_multi_cpu (docs/training.md, "Several objects
# of your own in one model"):
#   'custom_objects=[mug,drill,box]'   or, with an object's own settings (conf/object/custom.yaml's keys),
#   'custom_objects=[mug,drill,{name: box, symmetric: true}]'
# Class index = position in the list (also the class field of Occlusion-style labels), obj_id = position
# + 1 unless given, the diameter from the mesh unless given, symmetric false unless given.
custom_objects: ???
objects: ${s6d.custom_objects:${custom_objects}}
