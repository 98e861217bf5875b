# Several GPUs (one process each). The non-finite-loss guard keeps the ranks in step.
# The datamodule's loaders shard by rank themselves (MultiScaleBatchSampler, docs/data.md), so Lightning
# must not put its DistributedSampler in: use_distributed_sampler is false. PoseModule gathers the
# ranks' evaluation records, so every rank logs the same metrics; rank 0 writes the files.
defaults:
  - default
  - _self_

accelerator: gpu
devices: 2
num_nodes: 1
strategy: ddp
use_distributed_sampler: false
sync_batchnorm: true
