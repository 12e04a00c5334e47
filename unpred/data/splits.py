"""Train/validation/test split by vehicle id, the CS-LSTM rule
(docs/method/data.md#lane-change-scenarios).

Within each (dataset, period) file, vehicles with id <= train * max_id are train, those with
id <= val * max_id validation, the rest test. Predictor samples and lane changes use the same
rule, so a lane change is in the split of its ego vehicle and the predictor never trained on
a test lane changer's own track.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

SPLITS = ("train", "val", "test")


def split_of_ids(
    vehicle_ids: np.ndarray, max_id: int | np.ndarray, train: float = 0.7, val: float = 0.8
) -> np.ndarray:
    """Split names (object array) for ``vehicle_ids`` of a file whose largest id is ``max_id``."""
    assert 0.0 < train <= val <= 1.0, (train, val)
    ids = np.asarray(vehicle_ids, dtype=np.float64)
    return np.where(
        ids <= train * max_id, "train", np.where(ids <= val * max_id, "val", "test")
    ).astype(object)


def vehicle_splits(tracks: pd.DataFrame, train: float = 0.7, val: float = 0.8) -> pd.DataFrame:
    """One row per vehicle: dataset, period, vehicle_id, split."""
    vehicles = tracks[["dataset", "period", "vehicle_id"]].drop_duplicates().reset_index(drop=True)
    max_id = vehicles.groupby(["dataset", "period"])["vehicle_id"].transform("max").to_numpy()
    vehicles["split"] = split_of_ids(vehicles["vehicle_id"].to_numpy(), max_id, train, val)
    return vehicles
