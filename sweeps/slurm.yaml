# Run a multirun's jobs as SLURM jobs (hydra-submitit-launcher), e.g. the 13 LINEMOD objects at once:
#   python train.py -m -cd sweeps -cn slurm experiment=linemod data.root=/data/LINEMOD \
#       object=ape,benchvise,cam,can,cat,driller,duck,eggbox,glue,holepuncher,iron,lamp,phone
# Set partition/account for your cluster: hydra.launcher.partition=gpu hydra.launcher.account=… (both
# unset here, so that the same jobs also run on this machine: hydra/launcher=submitit_local)
defaults:
  - train
  - override hydra/launcher: submitit_slurm
  - _self_

trainer:
  accelerator: gpu
  devices: 1
hydra:
  launcher:
    timeout_min: 2880
    nodes: 1
    tasks_per_node: 1
    gpus_per_node: 1
    cpus_per_task: 8
    mem_gb: 32
    submitit_folder: ${hydra.sweep.dir}/.submitit/%j
