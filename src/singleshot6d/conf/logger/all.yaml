defaults:
  - wandb
  - tensorboard
