# @package _global_
# The package's self-check (docs/method/synthetic_world.md): the whole pipeline on the synthetic world with the
# planted caution effect on (default) and off, same seeds otherwise:
#   python train.py experiment=known_answer
#   python train.py experiment=known_answer data.generator.planted_effect=false
# then python evaluate.py run_dir=outputs/synthetic/known_answer_effect{True,False}
#   evaluation=known_answer (its comparisons: conf/evaluation/known_answer.yaml).
# Besides the paper's two rewards it fits the shuffled placebo and a positive control whose
# z is the generator's own erratic label (z: labels), the z a perfect measure would give.
#
# Its world differs from the default one in two keys, both to give the check power: three
# times as many erratic drivers (so that about a third of lane changes have an erratic target-lane
# leader or follower, against 13 %), and periods twice as long (more lane changes to learn
# theta from and to test on). It is written to its own folder, so the default world stays.
run_name: known_answer_effect${data.generator.planted_effect}
data:
  root: ${paths.data_dir}/synthetic/known_answer_seed${data.generator.seed}_effect${data.generator.planted_effect}
  generator:
    erratic_fraction: 0.3
    duration_s: 360.0
reward:
  models:
    placebo_noise: null
    sigma: null
    labels:
      features: [phi_d, phi_v, phi_a, phi_p, phi_f, phi_pz, phi_fz]
      z: labels
