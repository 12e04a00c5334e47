# @package _global_
# An Optuna search (hydra-optuna-sweeper: pip install -e ".[optuna]") over the keys of the grid
# in conf/hparams_search/paper_grid.yaml, minimising what train.py returns (`objective`, the
# training MEE_w+ by default: the paper's rule):
#   python train.py hparams_search=optuna predictor.checkpoint=PATH/TO/best.ckpt
# hydra.sweeper.n_trials=N sets the budget; the best setting is in
# multirun/<dataset>/<date_time>/optimization_results.yaml.
defaults:
  - override /hydra/sweeper: optuna
  - override /hydra/sweeper/sampler: tpe

hydra:
  mode: MULTIRUN
  sweeper:
    direction: minimize
    study_name: unpred_features
    storage: null
    n_trials: 40
    n_jobs: 1
    sampler:
      seed: ${seed}
    params:
      features.t_p: tag(log, interval(0.25, 4.0))
      features.t_f: tag(log, interval(0.25, 4.0))
      features.c: tag(log, interval(0.1, 10.0))
      features.c_p: tag(log, interval(100.0, 500000.0))
      features.c_f: tag(log, interval(100.0, 500000.0))
      preprocess.smoothing_s: interval(0.1, 1.5)
