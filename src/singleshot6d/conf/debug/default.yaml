# @package _global_
# Debugging base: own task name (logs/debug/...), no loggers (metrics.json is still written),
# deterministic, data loaded in-process.
task_name: debug
logger: null
callbacks:
  lr_monitor: null  # needs a logger
trainer:
  max_epochs: 1
  deterministic: true
  detect_anomaly: false
data:
  loader:
    num_workers: 0
