# Synthetic data of the built-in objects (or any mesh: object=custom object.name=foo object.mesh=foo.ply),
# rendered once into root and reused (LINEMOD and BOP layouts). Sized for the CPU demo.
_target_: singleshot6d.data.datamodule.PoseDataModule
_convert_: all  # plain lists/dicts: the checkpoint stores these hyper-parameters
layout: synthetic
# one cache folder per object set and rendering settings (named by singleshot6d.resolvers._synthetic_root);
# other changed settings make the datamodule ask for a new root
root: ${s6d.synthetic_root:${paths.data_dir},${objects},${.synthetic}}
objects: ${s6d.names:${objects}}
class_indices: ${s6d.positions:${objects}}  # class index in the model = position in `objects`
diameters: ${s6d.by_name:${objects},diameter}
symmetric: ${s6d.where:${objects},symmetric}
synthetic:  # what is rendered (singleshot6d.data.settings.SyntheticSettings)
  meshes: ${s6d.by_name:${objects},mesh}
  mesh_scale: 1.0  # unit of a custom object.mesh → metres
  num_train: 1500  # frames per object
  num_test: 200
  seed: 0
  multi_object: 0  # >0: also an Occlusion-style split with this many objects per frame
  # (width, height) of the rendered images, LINEMOD's camera scaled to it. The CPU demo renders 320×240:
  # a 256 px network input then keeps the full resolution and loading stays cheap on 2 cores. Pixel
  # thresholds (proj5) are in pixels of these images: 5 px here is as strict as 10 px at 640×480.
  # data.synthetic.image_size=[640,480] renders LINEMOD-sized frames.
  image_size: [320, 240]
  backgrounds: null  # folder of background photos; null: package photos + procedural textures
  pose:  # random poses (singleshot6d.data.synthesize.PoseRanges)
    span_px: [65, 120]  # projected diameter, px of a 640-wide image: a 13 cm object at LINEMOD's 0.65–1.15 m
    elevation_deg: [5, 85]  # viewpoint above the object's xy plane (upper hemisphere, as LINEMOD)
    inplane_deg: 45  # ± rotation about the optical axis
    margin: 0.3  # fraction of the span kept between the projected origin and the image border
val_split: null  # null: the test split (as singleshotpose); test_occlusion for the multi-object split
test_split: null
val_max_images: 64  # validation on the first images only (the final test uses the whole split)
# augment: the training augmentation (data/augment/, picked by the recipe)
loader:
  batch_size: 8
  num_workers: 1
input_size: 256  # the network's val/test input side (multiple of 32)
test_size: null  # val/test input side if set (e.g. data.test_size=544: evaluate at another size); null: input_size
train_sizes: [224, 256, 288]
size_period: 10
multiscale: true
max_objects: 50
# the intrinsics of every image: 'fx,fy,cx,cy' (quoted: data.camera="'572.4,573.6,325.3,242.0'"), a list
# data.camera=[572.4,573.6,325.3,242.0], or a camera.json ({fx,fy,cx,cy}, {K} or BOP {cam_K}; optional
# width/height), as predict.py camera= and the checker's --camera. null: the dataset's manifest camera
camera: null
# check the data before the first step with the data checker's rules (docs/data.md, "Training's data check"):
# strict: stop on an error (exit 1, each problem with its file and line) | warn: log and go on | off
validate: strict
seed: ${seed}
