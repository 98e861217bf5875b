# Several GPUs (one process each). The non-finite-loss guard keeps the ranks in step.
defaults:
  - default
  - _self_

accelerator: gpu
devices: 2
num_nodes: 1
strategy: ddp
sync_batchnorm: true
precision: 32
