# DDP on CPU processes (gloo), e.g. to test multi-process training without GPUs:
# python train.py trainer=ddp_cpu [trainer.devices=N]. SyncBatchNorm needs GPUs, so it is off.
defaults:
  - ddp
  - _self_

accelerator: cpu
devices: 2
sync_batchnorm: false
