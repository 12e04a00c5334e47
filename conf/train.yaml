# python train.py: prepare data -> train or reuse the predictor -> z -> learn theta_w, theta_w+
# -> plan the training lane changes. Returns the training MEE_w+ (for sweepers).
defaults:
  - paths: default
  - hydra: default
  - data: synthetic
  - preprocess: default
  - predictor: cslstm
  - trainer: default
  - features: default
  - reward: paper
  - irl: laplace
  - planner: lbfgs
  - _self_
  - experiment: null

task_name: train
run_name: default          # outputs/<dataset>/<run_name>: rerunning the same run reuses its stages
seed: 0                    # the one seed: synthetic world, predictor sampling and training
device: cpu                # cpu | cuda | auto: IRL derivatives and the planner
num_threads: 1             # torch threads of the numerical core (1 on 2-core machines)
run_dir: ${hydra:runtime.output_dir}
objective: train/mee_wplus # what train.py returns to a sweeper (lower is better)
irl_bootstrap:             # intervals of theta over the demonstrations: results/weights.md
  method: linearised       # one Newton step per resample (seconds in all) | refit: a full IRL
                           # fit per resample (about 1 min each at p = 7 on one CPU thread)
  resamples: 2000          # 0: observed-information (Wald) intervals only
  confidence: 0.95

predictor:
  z:
    device: ${device}
