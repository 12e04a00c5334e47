# CS-LSTM trajectory predictor (docs/method/predictor.md) and the unpredictability measure z
# (docs/method/unpredictability.md); every key and its default in unpred.schema.PredictorConfig.
# Training budget: about 1,000 training samples/s on one CPU thread at batch 128, so
# max_train_samples x (pretrain_epochs + train_epochs) = 20,000 x 8 = 160,000 sample passes
# is about 2.5 minutes, plus the validation and test passes (no gradients, cheaper): about
# 3-4 minutes on the default synthetic world (3 periods x 180 s x 5 lanes, ~32,000 training
# samples at one per second of track, of which 20,000 are drawn). The reference NGSIM
# training used every sample (every 0.2 s) for the same 5 + 3 epochs:
#   predictor.data.stride_frames=2 predictor.data.max_train_samples=null
# predictor.data.batching=frame (default) keeps each frame's samples together and encodes each
# distinct history once: about 2x the training samples/s of plain batches (=sample) at the same
# test RMSE (bench_predictor.py).
# Where this differs from the reference CS-LSTM code, and the options that give its choices
# (training.maneuver_loss=reference_bce, data.neighbour_splits=same, ...): the table in
# docs/method/predictor.md#departures-from-the-reference-code.
