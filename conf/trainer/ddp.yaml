# Several GPUs of one machine, one process each (metrics are summed across processes).
accelerator: gpu
devices: -1
strategy: ddp
deterministic: warn
