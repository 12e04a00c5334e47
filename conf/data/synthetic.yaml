# The embedded default world (SPEC 10): generated on first use into data.root in the NGSIM
# 18-column format and read back through the NGSIM reader like real data.
name: synthetic
reader: ngsim
root: ${paths.data_dir}/synthetic/seed${data.generator.seed}_effect${data.generator.planted_effect}
periods:
  t0: {file: trajectories-t0.txt}
  t1: {file: trajectories-t1.txt}
  t2: {file: trajectories-t2.txt}
timezone: UTC
excluded_lanes: []
lane_boundaries_ft: null           # the generator writes Lane_ID
default_length_m: 4.5
generate: true                     # write the world into data.root if it is not there yet
generator:                         # unpred.data.synthetic.SyntheticConfig: every key and its default
  seed: ${seed}
  planted_effect: true             # lane changers keep extra distance from erratic neighbours
  duration_s: 180.0                # recorded seconds per period (~200-330 usable lane changes each)
