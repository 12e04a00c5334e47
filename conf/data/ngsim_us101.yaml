# NGSIM US-101 (Hollywood Freeway), 15 June 2005. Put the three original trajectory files in
# data.root, or point every period's `file` at the data.gov combined CSV (then `location`,
# `start` and `end` pick the rows of that period; times are local, America/Los_Angeles).
# data.root=<folder> is required.
defaults:
  - ngsim_schema
  - _self_

name: us101
periods:
  t0: {file: trajectories-0750am-0805am.txt, location: us-101, start: "07:50", end: "08:05"}
  t1: {file: trajectories-0805am-0820am.txt, location: us-101, start: "08:05", end: "08:20"}
  t2: {file: trajectories-0820am-0835am.txt, location: us-101, start: "08:20", end: "08:35"}
excluded_lanes: [6, 7, 8]          # 6 auxiliary, 7 on-ramp, 8 off-ramp: merges are not lane changes
lane_boundaries_ft: [0, 12, 24, 36, 48, 60, 72]  # Local_X edges of lanes 1..6, used only without Lane_ID
