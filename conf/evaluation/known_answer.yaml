# @package _global_
# The comparisons of the known-answer check (docs/method/synthetic_world.md) on a run of
# `python train.py experiment=known_answer`, which fits the shuffled placebo and the labels
# control beside the paper's two rewards:
#   python evaluate.py run_dir=outputs/synthetic/known_answer_effectTrue evaluation=known_answer
# The check decides on baseline and placebo_shuffled (or, with placebo=placebo_stratified, the
# stratified placebo) against unpredictability (or, with aware=unpredictability_before_start,
# against the z that cannot see the lane change); labels shows what a perfect z would give.
two_stage:
  comparisons:
    - [baseline, unpredictability]
    - [baseline, labels]
    - [placebo_shuffled, unpredictability]
    - [placebo_stratified, unpredictability]
    - [baseline, unpredictability_before_start]
    - [placebo_shuffled, unpredictability_before_start]
