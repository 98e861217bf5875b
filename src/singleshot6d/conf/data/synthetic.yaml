# Synthetic data of the built-in objects (or any mesh: object=custom object.name=foo object.mesh=foo.ply),
# rendered once into root and reused (LINEMOD and BOP layouts). Sized for the CPU demo.
defaults:
  - /base/data@_here_
  - _self_

layout: synthetic
# one cache folder per object set and rendering settings (named by singleshot6d.core.resolvers._synthetic_root);
# other changed settings make the datamodule ask for a new root
root: ${s6d.synthetic_root:${paths.data_dir},${objects},${.synthetic}}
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
  camera: null  # [fx, fy, cx, cy] px of image_size; null: LINEMOD's camera scaled to image_size
  pose:  # random poses (singleshot6d.data.poses.PoseRanges)
    span_px: [65, 120]  # projected diameter, px of a 640-wide image: a 13 cm object at LINEMOD's 0.65–1.15 m
    elevation_deg: [5, 85]  # viewpoint above the object's xy plane (upper hemisphere, as LINEMOD)
    inplane_deg: 45  # ± rotation about the optical axis
    margin: 0.3  # fraction of the span kept between the projected origin and the image border
val_split: null  # null: the test split (as singleshotpose); test_occlusion for the multi-object split
test_split: null
val_max_images: 64  # validation on the first images only (the final test uses the whole split)
loader:
  batch_size: 8
  num_workers: 1
input_size: 256  # the CPU demo's val/test side
train_sizes: [224, 256, 288]
