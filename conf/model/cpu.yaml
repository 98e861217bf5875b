# The paper's network at a quarter of the channels: the CPU demo's size (DESIGN §6).
defaults:
  - paper
  - _self_

width: 0.25
