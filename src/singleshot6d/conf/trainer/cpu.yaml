# CPU training. precision: auto (conf/trainer/default.yaml) takes bf16 autocast where the CPU computes
# bf16 natively (AMX, AVX512-BF16) and float32 elsewhere; loss and decoding always run in float32.
defaults:
  - default
  - _self_

accelerator: cpu
