"""The Laplace likelihood at the planner's optimum: a consistent estimator of theta beside the
paper's expansion around each demonstration (docs/method/optimum.md)."""

from unpred.irl.optimum.fit import fit_optimum
from unpred.irl.optimum.likelihood import (
    OptimumEval,
    Sensitivity,
    best_scale,
    curvature_at_optimum,
    gaussian_terms,
    optimum_log_likelihood,
    optimum_value_and_grad,
    sensitivities,
)
from unpred.irl.optimum.objective import OptimumObjective, OptimumPoint
from unpred.irl.optimum.planning import TightPlans, tight_plans
from unpred.irl.optimum.result import EXTRA_STARTS, INITIAL_PLANS, OptimumConfig, OptimumResult

__all__ = [
    "EXTRA_STARTS",
    "INITIAL_PLANS",
    "OptimumConfig",
    "OptimumEval",
    "OptimumObjective",
    "OptimumPoint",
    "OptimumResult",
    "Sensitivity",
    "TightPlans",
    "best_scale",
    "curvature_at_optimum",
    "fit_optimum",
    "gaussian_terms",
    "optimum_log_likelihood",
    "optimum_value_and_grad",
    "sensitivities",
    "tight_plans",
]
