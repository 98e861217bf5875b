# The paper's optimiser: SGD, lr 1e-3 divided by 10 every 100 epochs (momentum and weight decay as in
# the released yolo-pose.cfg). Factories (`_partial_`): PoseModule calls them with its parameters.
optimizer:
  _target_: torch.optim.SGD
  _partial_: true
  lr: 1.0e-3
  momentum: 0.9
  weight_decay: 5.0e-4
scheduler:
  _target_: torch.optim.lr_scheduler.StepLR
  _partial_: true
  step_size: 100  # in units of `interval`
  gamma: 0.1
interval: epoch  # the scheduler steps every epoch | step
