# root_dir: where the command was started. Generated synthetic data is cached under data_dir;
# every run writes into its own new directory under log_dir (see conf/hydra/default.yaml).
root_dir: ${hydra:runtime.cwd}
data_dir: ${paths.root_dir}/data
log_dir: ${paths.root_dir}/logs
output_dir: ${hydra:runtime.output_dir}
