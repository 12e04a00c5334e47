# NGSIM I-80 from the data.gov combined CSV (or its .zip) in data.root: each period of
# ngsim_i80 picks its rows by Location and by its start/end time window.
#   python train.py data=ngsim_i80_datagov data.root=/data/ngsim
defaults:
  - ngsim_i80
  - _self_

periods:
  t0: {file: &csv Next_Generation_Simulation__NGSIM__Vehicle_Trajectories_and_Supporting_Data.csv}
  t1: {file: *csv}
  t2: {file: *csv}
