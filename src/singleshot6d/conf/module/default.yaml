# singleshot6d.training.module.PoseModule, assembled from the other groups (train.yaml, eval.yaml).
_target_: singleshot6d.training.module.PoseModule
_convert_: all
objects: ${objects}
net: ${model}
loss: ${loss}
optimizer: ${optim.optimizer}
scheduler: ${optim.scheduler}
scheduler_interval: ${optim.interval}
decode: ${decode}
evaluation: ${evaluation}
visualization:
  num_images: 16  # overlays (GT green, prediction blue) per validation, saved under <run>/images/
  columns: 4
  every_n_epochs: 1
  min_score: 0.5  # predictions of classes absent from an image are drawn from this score on
  tile_size: 320  # tiles: the original image in its aspect ratio, at most this many px wide or high
  axes: false  # true: also the predicted pose's x (red), y (yellow), z (cyan) axes, half the diameter long
max_nonfinite_steps: 10  # a NaN/inf loss, output or BatchNorm statistic skips its step without a trace; this many in a row stop the run
channels_last: true  # train in the channels_last memory format: same arithmetic, faster CPU convolutions
