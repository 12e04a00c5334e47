# @package _global_
# The package's self-check (SPEC 10): the whole pipeline on the synthetic world with the
# planted caution effect on (default) and off, same seeds otherwise:
#   python train.py experiment=known_answer
#   python train.py experiment=known_answer data.generator.planted_effect=false
# then python evaluate.py run_dir=outputs/synthetic/known_answer_effect{True,False}.
# Besides the paper's two rewards it fits the shuffled placebo and a positive control whose
# z is the generator's own erratic label (z: labels), the z a perfect measure would give.
run_name: known_answer_effect${data.generator.planted_effect}
reward:
  models:
    placebo_noise: null
    sigma: null
    labels:
      features: [phi_d, phi_v, phi_a, phi_p, phi_f, phi_pz, phi_fz]
      z: labels
