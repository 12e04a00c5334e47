# python prepare.py: turn a dataset into lane-change scenarios per split.
# Every key, its type and its default: unpred.schema.PrepareConfig (--cfg job prints them).
defaults:
  - prepare_schema
  - paths: default
  - hydra: default
  - data: synthetic
  - preprocess: default
  - _self_

cache_dir: ${paths.data_dir}/prepared/${data.name}  # outputs go to <cache_dir>/<fingerprint>/
