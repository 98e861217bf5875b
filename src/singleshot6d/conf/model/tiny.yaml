# An eighth of the channels: for tests and smoke runs.
defaults:
  - paper
  - _self_

width: 0.125
