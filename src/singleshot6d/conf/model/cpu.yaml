# The paper's network at a quarter of the channels: the CPU demo's size (docs/method.md, "CPU sizes").
defaults:
  - paper
  - _self_

width: 0.25
# starts from the packaged pose-pretrained trunk of this width (docs/training.md, "A pose-pretrained
# trunk"; trained on 223 other objects, never the demo's duck); null: from scratch
init_weights: pretrained
