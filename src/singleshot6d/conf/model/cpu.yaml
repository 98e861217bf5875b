# The paper's network at a quarter of the channels: the CPU demo's size (docs/method.md, "CPU sizes").
defaults:
  - paper
  - _self_

width: 0.25
