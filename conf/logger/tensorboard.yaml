# TensorBoard of the predictor's training in run_dir/predictor/tensorboard:
# unpred.predictor.training.TensorBoardLoggerConfig.
