# root_dir: where the command was started (${s6d.cwd:}, not ${hydra:runtime.cwd}: a multirun builds
# hydra.sweep.dir from it before any job has a HydraConfig). Generated synthetic data is cached under data_dir;
# every run writes into its own new directory under log_dir (see conf/hydra/default.yaml).
root_dir: ${s6d.cwd:}
data_dir: ${paths.root_dir}/data
log_dir: ${paths.root_dir}/logs
output_dir: ${hydra:runtime.output_dir}
