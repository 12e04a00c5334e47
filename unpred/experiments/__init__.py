"""What is built on the pipeline's stages: the two-stage interval, the zig-zag experiment,
cross-dataset transfer, the known-answer and well-specified self-checks, sweep summaries."""
