# python -m unpred.experiments.aggregate multirun_dir=MULTIRUN_DIR: one row per job of a Hydra
# sweep, sweep_summary.{csv,md} and best.json (the job with the lowest metric) in the sweep
# folder. Exit status 0, or 2 on bad input. The keys, their types and defaults: AggregateConfig
# in unpred/experiments/aggregate.py (`--cfg job` prints them).
defaults:
  - aggregate_schema
  - _self_

hydra:
  run:
    # Hydra's .hydra/ and the log; not in the sweep folder, which a typo'd path would create
    dir: outputs/aggregate/${now:%Y-%m-%d_%H-%M-%S}
  job:
    name: aggregate
