# Lightning's Trainer on a CPU: unpred.predictor.training.TrainerConfig. max_epochs and
# gradient_clip_val come from predictor.training; the callbacks and the logger from their groups.
