# The Trainer's callbacks: unpred.predictor.training.CallbacksConfig. model_checkpoint keeps
# run_dir/predictor/checkpoints/best.ckpt (lowest val/nll) and last.ckpt.
