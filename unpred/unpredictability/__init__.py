"""Unpredictability z: the predictor's recent error on each neighbour, and the other z sources
the rewards can read (the predictor's sigma, placebos, the generator's labels)."""
