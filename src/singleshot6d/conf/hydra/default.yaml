# Every run gets a new directory named by its start time to the microsecond, so a run (a resumed one
# included) never writes into an earlier run's directory. Multiruns: one directory, a subfolder per job.
run:
  dir: ${paths.log_dir}/${task_name}/runs/${now:%Y-%m-%d_%H-%M-%S_%f}
sweep:
  dir: ${paths.log_dir}/${task_name}/multiruns/${now:%Y-%m-%d_%H-%M-%S_%f}
  subdir: ${hydra.job.num}
job:
  name: ${task_name}  # the log file's name (train.log …) whichever entry point started it
  chdir: false
