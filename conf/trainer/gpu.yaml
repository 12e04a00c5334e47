# One CUDA GPU. cuDNN's LSTM has no fully deterministic kernels, so determinism only warns.
accelerator: gpu
deterministic: warn
