"""Max-ent IRL with the Laplace approximation (docs/method/irl.md): the likelihood, its
regulariser, screening of demonstrations, the bound-constrained solver, intervals of theta and
draws from the fitted model."""

from unpred.irl.likelihood import (
    LaplaceEval,
    best_scale,
    combine,
    laplace_hessian,
    laplace_log_likelihood,
    laplace_value_and_grad,
)
from unpred.irl.regulariser import smallest_regulariser
from unpred.irl.result import REGULARISATIONS, IRLConfig, IRLResult
from unpred.irl.screening import null_direction, screen_demonstrations
from unpred.irl.solver import fit_irl

__all__ = [
    "REGULARISATIONS",
    "IRLConfig",
    "IRLResult",
    "LaplaceEval",
    "best_scale",
    "combine",
    "fit_irl",
    "laplace_hessian",
    "laplace_log_likelihood",
    "laplace_value_and_grad",
    "null_direction",
    "screen_demonstrations",
    "smallest_regulariser",
]
