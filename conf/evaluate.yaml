# python evaluate.py run_dir=outputs/<dataset>/<run_name>: plan the train and test lane changes
# of a training run under every reward; tables, figures and TensorBoard in that folder.
# Every key, its type and its default: unpred.schema.EvaluateConfig (--cfg job prints them).
#   python evaluate.py run_dir=... evaluation=known_answer   the comparisons of that experiment
defaults:
  - evaluate_schema
  - hydra: default
  - _self_
  - evaluation: null

hydra:
  run:
    dir: ${run_dir}/evaluation
