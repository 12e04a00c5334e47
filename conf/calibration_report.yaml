# python -m unpred.experiments.calibration_report out_dir=STUDY: power and false-positive rate
# of the calibration study's replicates (unpred/experiments/calibration_report.py).
defaults:
  - calibration_report_schema
  - _self_

hydra:
  run:
    dir: ${out_dir}/hydra/report-${now:%Y-%m-%d_%H-%M-%S}
  job:
    name: calibration_report
