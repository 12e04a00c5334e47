# python -m unpred.experiments.calibration run_dir=RUN_DIR condition=planted|null replicate=N:
# one replicate of the well-specified check for the calibration study (a multirun gives many:
# see unpred/experiments/calibration.py). The keys, their types and defaults:
# CalibrationConfig in unpred/experiments/calibration.py (`--cfg job` prints them).
defaults:
  - calibration_schema
  - _self_

hydra:
  run:
    dir: ${run_dir}/calibration/hydra/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: ${run_dir}/calibration/hydra/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    name: calibration
