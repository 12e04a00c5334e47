# python -m unpred.experiments.idm_seeds runs_dir=outputs/synthetic out_dir=DIR: the IDM
# known-answer check over world seeds (unpred/experiments/idm_seeds.py, docs/selfcheck.md).
defaults:
  - idm_seeds_schema
  - _self_

hydra:
  run:
    dir: ${out_dir}/hydra/${now:%Y-%m-%d_%H-%M-%S}
  job:
    name: idm_seeds
