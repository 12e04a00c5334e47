# Feature hyperparameters shared by every reward (docs/method/features.md, swept in
# docs/method/sweeps.md): every key, its default and why in unpred.reward.features.FeatureConfig.
