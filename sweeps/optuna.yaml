# Optuna (TPE) search over a few hyper-parameters, maximising `optimized_metric` (what train.py returns):
#   python train.py -m -cd sweeps -cn optuna [overrides]     (hydra.sweeper.n_trials=… to change the budget)
# → logs/train/multiruns/<time>/optuna.md and optuna.csv (one row per trial: the sampled values, metrics).
defaults:
  - train
  - override hydra/sweeper: optuna
  - _self_

optimized_metric: val/proj5_best
hydra:
  sweeper:
    sampler:
      _target_: optuna.samplers.TPESampler
      seed: ${seed}
    direction: maximize
    study_name: singleshot6d
    storage: null
    n_trials: 20
    n_jobs: 1
    params:
      optim.optimizer.lr: tag(log, interval(1e-4, 3e-3))
      optim.optimizer.weight_decay: choice(0.0, 1e-5, 1e-4)
      loss.pretrain_epochs: choice(2, 4, 8)
      loss.weights.conf_object: interval(1.0, 10.0)
  callbacks:
    gather:
      _target_: singleshot6d.tasks.sweeps.GatherMetrics
      columns: [val/proj5_best, test/proj5, test/add10, test/proj_auc, test/proj_err_median_px]
      name: optuna
