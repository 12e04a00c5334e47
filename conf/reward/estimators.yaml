# The paper's rewards (conf/reward/paper.yaml) and the same two fitted again at the planner's
# optimum (irl.method=optimum, docs/method/optimum.md), so that one run tabulates both
# estimators side by side:  python train.py reward=estimators
defaults:
  - paper
  - _self_

models:
  baseline_optimum:
    features: [phi_d, phi_v, phi_a, phi_p, phi_f]
    estimator: optimum
  unpredictability_optimum:
    features: [phi_d, phi_v, phi_a, phi_p, phi_f, phi_pz, phi_fz]
    z: observed
    estimator: optimum
