# python -m unpred.experiments.z_separation run_dir=RUN_DIR: how well z separates the synthetic
# world's erratic neighbours from steady ones, for each look-back t_n and z window. The keys,
# their types and defaults: ZSeparationConfig in unpred/experiments/z_separation.py
# (`--cfg job` prints them).
defaults:
  - z_separation_schema
  - _self_

hydra:
  run:
    dir: ${run_dir}/z_separation/${now:%Y-%m-%d_%H-%M-%S}   # Hydra's .hydra/ and the log
  job:
    name: z_separation
