# highD (ika, RWTH Aachen). data.root is the folder holding XX_tracks.csv, XX_tracksMeta.csv
# and XX_recordingMeta.csv. Each recording and driving direction is one period
# ("01_dir1", "01_dir2", ...); the results table pools them into one highD row.
# data.root=<folder> is required.
defaults:
  - highd_schema
  - _self_

recordings: ["01", "02", "03"]
