# python train.py: prepare data -> train or reuse the predictor -> z -> learn theta_w, theta_w+
# -> plan the training lane changes. Returns the training MEE_w+ (for sweepers).
# Every key, its type and its default: unpred.schema.TrainConfig (python train.py --cfg job).
defaults:
  - train_schema
  - paths: default
  - hydra: default
  - data: synthetic
  - preprocess: default
  - predictor: cslstm
  - trainer: default
  - callbacks: default
  - logger: tensorboard
  - features: default
  - reward: paper
  - irl: laplace
  - planner: lbfgs
  - _self_
  - method: null
  - experiment: null
  - hparams_search: null

run_dir: ${hydra:runtime.output_dir}
predictor:
  training:
    seed: ${seed}
  z:
    device: ${device}
    num_threads: ${predictor.num_threads}
