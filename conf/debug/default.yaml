# @package _global_
# Debugging base: own task name (logs/debug/...), no loggers, deterministic, data loaded in-process.
task_name: debug
logger: null
trainer:
  max_epochs: 1
  deterministic: true
  detect_anomaly: false
data:
  num_workers: 0
