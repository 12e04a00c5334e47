# NGSIM US-101 from the data.gov combined CSV ("Next Generation Simulation (NGSIM) Vehicle
# Trajectories and Supporting Data", or its .zip) in data.root: each period of ngsim_us101
# picks its rows by Location and by its start/end time window.
#   python train.py data=ngsim_us101_datagov data.root=/data/ngsim
defaults:
  - ngsim_us101
  - _self_

periods:
  t0: {file: &csv Next_Generation_Simulation__NGSIM__Vehicle_Trajectories_and_Supporting_Data.csv}
  t1: {file: *csv}
  t2: {file: *csv}
