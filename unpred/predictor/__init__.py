"""CS-LSTM trajectory predictor (docs/method/predictor.md): network, samples, Lightning wrapper,
checkpoints.

- :mod:`unpred.predictor.cslstm`: the plain ``nn.Module``
- :mod:`unpred.predictor.samples`: samples, grids and batches from the canonical tracks table
- :mod:`unpred.predictor.datamodule`: the LightningDataModule (CS-LSTM split)
- :mod:`unpred.predictor.lit`: the LightningModule (MSE pretraining, then NLL + manoeuvre loss)
- :mod:`unpred.predictor.callbacks`: the ModelCheckpoint that picks the best NLL epoch
- :mod:`unpred.predictor.accuracy`: NLL, RMSE per horizon, constant-velocity baseline
- :mod:`unpred.predictor.checkpoint`: safe loading and config checks
- :mod:`unpred.predictor.training`: the pipeline stage ``train_or_load_predictor``
"""
