# @package _global_
# The grid of docs/method/sweeps.md over the feature hyperparameters and the smoothing width,
# run by Hydra's basic sweeper (3^6 = 729 jobs; narrow an axis on the command line, e.g.
# hydra.sweeper.params.features.c=1.0). Reuse one trained predictor in every job:
#   python train.py hparams_search=paper_grid predictor.checkpoint=PATH/TO/best.ckpt \
#       hydra/launcher=joblib hydra.launcher.n_jobs=2
#   python -m unpred.experiments.aggregate multirun/synthetic/<date_time>   # table + best.json
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      features.t_p: 0.5,1.0,2.0
      features.t_f: 0.5,1.0,2.0
      features.c: 0.5,1.0,2.0
      features.c_p: 5000.0,20000.0,50000.0
      features.c_f: 5000.0,20000.0,50000.0
      preprocess.smoothing_s: 0.25,0.5,1.0
