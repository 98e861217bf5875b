# No colour or geometric jitter; the backgrounds are still replaced (background_prob) and objects pasted
# (paste_max) as in paper.yaml. The CPU demo's choice (recipe/synthetic.yaml, docs/training.md).
defaults:
  - paper
  - _self_

hue: 0.0
saturation: 1.0
exposure: 1.0
scale_jitter: 0.0
translate_jitter: 0.0
