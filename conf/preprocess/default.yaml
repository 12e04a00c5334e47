# Smoothing, lane-change extraction and splits (docs/method/data.md): every key and its default
# in unpred.schema.PreprocessConfig (the split: unpred.predictor.datamodule.VehicleSplit).
