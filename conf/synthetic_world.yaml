# python -m unpred.data.synthetic out=DIR: write the synthetic NGSIM-format world (every
# period's trajectories, erratic labels, ground-truth lane changes and manifest.json) into DIR.
# Exit status 0, or 2 on bad input. The keys, their types and defaults: SyntheticWorldConfig in
# unpred/data/synthetic/__main__.py (`--cfg job` prints them); the world's other knobs keep the
# defaults of unpred/data/synthetic/parameters.py.
defaults:
  - synthetic_world_schema
  - _self_

hydra:
  run:
    dir: ${out}   # Hydra's .hydra/ and the log beside the world they describe
  job:
    name: synthetic_world
