# LINEMOD in the singleshotpose layout (docs/method.md, "Data layouts"), one model per object (object=cat …):
#   python train.py object=cat data=linemod data.root=/data/LINEMOD
_target_: singleshot6d.data.datamodule.PoseDataModule
_convert_: all  # plain lists/dicts: the checkpoint stores these hyper-parameters
layout: linemod
root: null  # the LINEMOD folder: <root>/<object>/JPEGImages, labels, mask, <object>.ply, train.txt, test.txt
objects: ${s6d.names:${objects}}
class_indices: ${s6d.positions:${objects}}  # class index in the model = position in `objects`
obj_ids: ${s6d.obj_ids:${objects}}  # BOP obj_id of each object (object.obj_id; null: from the LINEMOD names): the BOP CSV's obj_id and scene_id
diameters: ${s6d.by_name:${objects},diameter}
symmetric: ${s6d.where:${objects},symmetric}
train_split: train
val_split: test  # as singleshotpose; val_max_images limits it
test_split: test
val_max_images: null
allow_missing_masks: false  # true: objects without a mask file are used without (no background replacement), their number logged
# augment: the training augmentation (data/augment/, picked by the recipe)
mesh_views:  # training views rendered from each object's own mesh (docs/data.md, "Views from the dataset's mesh")
  mix: 0.0  # their share of the training images (0: none; 0.5: as many views as photos)
  cache_dir: ${paths.data_dir}/mesh_views  # rendered once, one folder per object, dataset and settings
  seed: 0
  backgrounds: null  # folder of background photos; null: the generator's package photos + textures
loader:
  batch_size: 16
  num_workers: 4
  pin_memory: true
input_size: 416  # the network's val/test input side; data.input_size=544 etc. for the resolution table
test_size: null  # val/test input side if set (e.g. data.test_size=544: evaluate at another size); null: input_size
train_sizes: [320, 352, 384, 416, 448, 480, 512, 544, 576, 608]  # multi-scale (paper)
size_period: 10  # batches per drawn size
multiscale: true
max_objects: 50
# the intrinsics of every image: 'fx,fy,cx,cy' (quoted: data.camera="'572.4,573.6,325.3,242.0'"), a list
# data.camera=[572.4,573.6,325.3,242.0], or a camera.json ({fx,fy,cx,cy}, {K} or BOP {cam_K}; optional
# width/height), as predict.py camera= and the checker's --camera. null: LINEMOD's camera (linemod, occlusion), each image's cam_K (bop)
camera: null
# check the data before the first step with the data checker's rules (docs/data.md, "Training's data check"):
# strict: stop on an error (exit 1, each problem with its file and line) | warn: log and go on | off
validate: strict
seed: ${seed}
