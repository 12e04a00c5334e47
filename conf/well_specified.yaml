# python -m unpred.experiments.well_specified run_dir=RUN_DIR: the well-specified known-answer
# check on a training run's own scenes, demonstrations drawn from the Laplace model of a known
# z-aware reward. Exit status 0 when it passes, 1 when it fails, 2 on bad input. The keys,
# their types and defaults: WellSpecifiedConfig in unpred/experiments/well_specified.py
# (`--cfg job` prints them).
defaults:
  - well_specified_schema
  - _self_

hydra:
  run:
    dir: ${run_dir}/well_specified/${now:%Y-%m-%d_%H-%M-%S}   # Hydra's .hydra/ and the log
  job:
    name: well_specified
