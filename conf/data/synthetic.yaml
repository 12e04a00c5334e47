# The embedded default world (docs/method/synthetic_world.md): generated on first use into
# data.root in the NGSIM 18-column format and read back through the NGSIM reader like real data.
# Every key and its default: unpred.schema.SyntheticSource, whose generator is
# unpred.data.synthetic.SyntheticConfig (e.g. data.generator.erratic_gap_shrink_m2=800).
defaults:
  - synthetic_schema
  - _self_

root: ${paths.data_dir}/synthetic/seed${data.generator.seed}_effect${data.generator.planted_effect}
periods:
  t0: {file: trajectories-t0.txt}
  t1: {file: trajectories-t1.txt}
  t2: {file: trajectories-t2.txt}
generator:
  seed: ${seed}
