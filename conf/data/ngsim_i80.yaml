# NGSIM I-80 (Emeryville, CA), 13 April 2005. Original files or the data.gov combined CSV,
# as for US-101. data.root=<folder> is required.
defaults:
  - ngsim_schema
  - _self_

name: i80
periods:
  t0: {file: trajectories-0400-0415.txt, location: i-80, start: "16:00", end: "16:15"}
  t1: {file: trajectories-0500-0515.txt, location: i-80, start: "17:00", end: "17:15"}
  t2: {file: trajectories-0515-0530.txt, location: i-80, start: "17:15", end: "17:30"}
excluded_lanes: [7]                # on-ramp
lane_boundaries_ft: [0, 12, 24, 36, 48, 60, 72, 84]
