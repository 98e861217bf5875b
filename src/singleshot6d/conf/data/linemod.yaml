# LINEMOD in the singleshotpose layout (docs/method.md, "Data layouts"), one model per object (object=cat …):
#   python train.py object=cat data=linemod data.root=/data/LINEMOD
_target_: singleshot6d.data.datamodule.PoseDataModule
_convert_: all  # plain lists/dicts: the checkpoint stores these hyper-parameters
layout: linemod
root: null  # the LINEMOD folder: <root>/<object>/JPEGImages, labels, mask, <object>.ply, train.txt, test.txt
objects: ${s6d.names:${objects}}
class_indices: ${s6d.positions:${objects}}  # class index in the model = position in `objects`
diameters: ${s6d.by_name:${objects},diameter}
symmetric: ${s6d.where:${objects},symmetric}
train_split: train
val_split: test  # as singleshotpose; val_max_images limits it
test_split: test
val_max_images: null
background_dir: null  # background photos for the masked background replacement (VOC JPEGImages in the paper)
allow_missing_masks: false  # true: objects without a mask file are used without (no background replacement), their number logged
augment: true
background_prob: 1.0
hue: 0.1  # darknet hue shift
saturation: 1.5  # up to a factor 1.5 (paper)
exposure: 1.5
scale_jitter: 0.2  # up to 20 % (paper)
translate_jitter: 0.2
paste_max: 0
max_overlap: 0.5
batch_size: 16
num_workers: 4
pin_memory: true
image_size: 416  # test input side; data.image_size=544 etc. for the resolution table
test_size: null  # val/test input side if set (e.g. data.test_size=544: evaluate at another size); null: image_size
train_sizes: [320, 352, 384, 416, 448, 480, 512, 544, 576, 608]  # multi-scale (paper)
size_period: 10  # batches per drawn size
multiscale: true
max_objects: 50
seed: ${seed}
