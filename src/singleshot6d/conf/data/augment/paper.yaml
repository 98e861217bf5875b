# The paper's training augmentation (docs/method.md, "Training recipe"; singleshot6d.data.augment).
# The recipe picks it (recipe/paper.yaml); choose another with data/augment=none, set one key with data.augment.hue=0.2.
enabled: true  # false: no augmentation at all (the plain resize)
background_dir: null  # background photos of the masked background replacement (VOC JPEGImages in the paper); null: package photos + procedural textures
background_prob: 1.0  # probability of replacing the background through the object masks
hue: 0.1  # darknet hue shift, ± fraction of the hue circle
saturation: 1.5  # up to a factor 1.5 (or 1/1.5)
exposure: 1.5
scale_jitter: 0.2  # up to 20 % of the image size
translate_jitter: 0.2
paste_max: 0  # multi-object augmentation: up to this many objects of other training images pasted in
max_overlap: 0.5  # most of an object's visible area a pasted object may cover
occluder_max: 0  # up to this many textured blobs drawn over the objects (not in the paper; experiment=trunk: 2)
occluder_max_cover: 0.5  # most of an object's visible area one occluder may cover
