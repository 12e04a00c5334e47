# python -m unpred.experiments.known_answer effect_on=RUN_DIR effect_off=RUN_DIR: the
# known-answer check on two evaluated runs of the synthetic world, the planted effect on and
# off (conf/experiment/known_answer.yaml). Exit status 0 when it passes, 1 when it fails, 2 on
# bad input. The keys, their types and defaults: KnownAnswerConfig in
# unpred/experiments/known_answer.py (`--cfg job` prints them).
defaults:
  - known_answer_schema
  - _self_

hydra:
  run:
    dir: outputs/known_answer/${now:%Y-%m-%d_%H-%M-%S}   # Hydra's .hydra/ and the log
  job:
    name: known_answer
