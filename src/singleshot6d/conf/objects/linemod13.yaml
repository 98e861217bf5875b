# @package _global_
# The 13 LINEMOD objects in the class order of the released multi-object (Occlusion) model
# (docs/method.md, "Data layouts"): class index in the model = position in `objects`.
defaults:
  - /object@linemod.ape: ape
  - /object@linemod.benchvise: benchvise
  - /object@linemod.cam: cam
  - /object@linemod.can: can
  - /object@linemod.cat: cat
  - /object@linemod.driller: driller
  - /object@linemod.duck: duck
  - /object@linemod.eggbox: eggbox
  - /object@linemod.glue: glue
  - /object@linemod.holepuncher: holepuncher
  - /object@linemod.iron: iron
  - /object@linemod.lamp: lamp
  - /object@linemod.phone: phone

objects: ${oc.dict.values:linemod}
