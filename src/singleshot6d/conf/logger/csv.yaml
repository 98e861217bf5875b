# Always written: <run dir>/csv/metrics.csv (every other logger config includes this one).
csv:
  _target_: lightning.pytorch.loggers.CSVLogger
  save_dir: ${paths.output_dir}
  name: csv
  version: ""
