"""Evaluation of planned trajectories against the human ones (docs/method/evaluation.md)."""

from unpred.evaluation.metrics import mean_euclidean_error, table_row, weighted_average_row

__all__ = ["mean_euclidean_error", "table_row", "weighted_average_row"]
