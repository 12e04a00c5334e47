# python evaluate.py run_dir=outputs/<dataset>/<run_name>: plan the train and test lane changes
# of a training run under both rewards; tables, figures and TensorBoard in that folder.
defaults:
  - hydra: default
  - _self_

task_name: evaluate
run_dir: ???               # a folder written by train.py
splits: [train, test]      # Table I (train) and Table II (test)
statistics:                # paired MEE differences: bootstrap over trajectories, Wilcoxon
  n_resamples: 10000
  confidence: 0.95
two_stage:                 # the interval of the MEE differences over training AND test resamples
  resamples: 100           # joint resamples: plans under the bootstrap weights of theta 1..100
                           # (irl_bootstrap of train.yaml); 0: off
  splits: [test]
  comparisons:             # (a, b): MEE_a - MEE_b, as in the paired tables
    - [baseline, unpredictability]
  statistics: [mean, median]   # of the resampled differences; the median resists the few plans
                               # that switch local optimum (the known-answer checks decide on it)
  confidence: 0.95
  batch_scenarios: 4000    # scenarios planned per optimiser call (memory bound)
figures:
  split: test
  scenarios: 3             # snapshots of the scenarios with the most unpredictable neighbours
  indices: []              # ... and these scenario indices of the split
  snapshot_times_s: [1.0, 3.0, 5.0]
  animate: true            # a GIF of the first chosen scenario
  models: [baseline, unpredictability]   # plans drawn in snapshots and the GIF (bands: all)
zigzag:                    # the artificial zig-zag experiment (paper Fig. 1): one neighbour weaves
  enabled: true
  split: test
  amplitude_m: 1.0         # lateral amplitude of the weave
  period_s: 3.0            # its period
  slot: target_preceding   # which neighbour weaves
  scenario: null           # index in the split; null: the eligible one closest to the human
  snapshot_step: null      # step of the figure; null: the lane-change step
transfer:                  # cross-dataset generalisation: this run's rewards on another dataset
  data: null               # a config of conf/data/ (ngsim_i80, highd, synthetic, ...); null: off
  overrides: {}            # its keys to change, e.g. +transfer.overrides.root=/data/i80
  splits: [test]           # tables in run_dir/transfer/<dataset>-<fingerprint>/results
hydra:
  run:
    dir: ${run_dir}/evaluation
