# Off by default; add it with callbacks=[default,early_stopping].
early_stopping:
  _target_: lightning.pytorch.callbacks.EarlyStopping
  monitor: val/proj5
  mode: max
  patience: 50  # validation runs without improvement
  min_delta: 0.0
