# CPU training. bf16 autocast is about 3× faster than fp32 on a CPU with AMX (docs/method.md, "CPU sizes"); loss and
# decoding always run in float32. Use trainer.precision=32 on a CPU without bf16 support.
defaults:
  - default
  - _self_

accelerator: cpu
precision: bf16-mixed
