# What every data config shares (PoseDataModule's arguments, docs/ARCHITECTURE.md "The data config"):
# data/linemod.yaml and data/synthetic.yaml start from it (`- /base/data@_here_`), the other data
# configs from those.
_target_: singleshot6d.data.datamodule.PoseDataModule
_convert_: all  # plain lists/dicts: the checkpoint stores these hyper-parameters
objects: ${s6d.names:${objects}}
class_indices: ${s6d.positions:${objects}}  # class index in the model = position in `objects`
diameters: ${s6d.by_name:${objects},diameter}
symmetric: ${s6d.where:${objects},symmetric}
# augment: the training augmentation (data/augment/, picked by the recipe)
input_size: 416  # the network's val/test input side (multiple of 32); data.input_size=544 etc. for the resolution table
test_size: null  # val/test input side if set (e.g. data.test_size=544: evaluate at another size); null: input_size
train_sizes: [320, 352, 384, 416, 448, 480, 512, 544, 576, 608]  # multi-scale (paper)
size_period: 10  # batches per drawn size
multiscale: true
max_objects: 50
# the intrinsics of every image: 'fx,fy,cx,cy' (quoted: data.camera="'572.4,573.6,325.3,242.0'"), a list
# data.camera=[572.4,573.6,325.3,242.0], or a camera.json ({fx,fy,cx,cy}, {K} or BOP {cam_K}; optional
# width/height), as predict.py camera= and the checker's --camera. null: the dataset's own (LINEMOD's
# camera for linemod and occlusion, each image's cam_K for bop, the manifest's camera for synthetic)
camera: null
# check the data before the first step with the data checker's rules (docs/data.md, "Training's data check"):
# strict: stop on an error (exit 1, each problem with its file and line) | warn: log and go on | off
validate: strict
seed: ${seed}
