# @package _global_
# The long pose pretraining continued from a trained trunk (docs/training.md, "The long pretraining
# in chunks"): experiment=trunk_long's 223 objects, cameras, jitter and chunks, in the conditions the
# packaged trunk learnt and one's own objects are seen in — 30–300 px across a 640-wide frame
# (uniform), the projected origin 0.3 of the span inside the border, no occluders — and AdamW's
# decoupled weight decay, which holds the convolutions' norms (and with them the effective step of
# the BatchNorm-scaled weights) where a constant learning rate with Adam lets them grow.
# Measured with Adam (the 10-minute own-object recipe on the held-out kettle after 20 minutes of
# pretraining from the packaged trunk, AMD EPYC AVX2): these conditions 17.1 px median 2D error,
# trunk_long's 24.4 px. The first chunk starts from the trunk given to
# `python -m singleshot6d.benchmarks.trunk next --from FILE`.
defaults:
  - trunk_long
  - _self_

data:
  synthetic:
    pose:
      span_px: [30, 300]
      span_log: false
      margin: 0.3
  augment:
    occluder_max: 0
optim:
  optimizer:
    _target_: torch.optim.AdamW
    weight_decay: 0.05  # each step shrinks the weights by the fraction lr × 0.05 (BatchNorm and biases excepted: training.module)
