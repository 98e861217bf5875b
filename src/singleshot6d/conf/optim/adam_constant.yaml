# Adam at a constant learning rate: a schedule that can be extended by any number of runs, each
# started from the last one's weights (experiment=trunk_long's chunks); the last run cools down with
# optim=adam_cosine.
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 1.0e-3
  weight_decay: 0.0
scheduler: null
interval: epoch
