"""Batched maximisation of N independent smooth objectives: L-BFGS and damped Newton.

Notation: N independent problems (rows), D variables each. An objective maps x (N, D) to
f (N,) where f[n] depends on x[n] only, so per-row gradients come from one backward pass of
``f.sum()``. Everything is float64 on the device of ``x0``.

Each row runs its own optimiser: its own L-BFGS history and two-loop recursion, its own line
search (every row has its own step length and acceptance; the rows still searching are
evaluated together), its own stopping test. A row that has stopped is frozen: its x no longer
changes and, with ``row_indexed=True``, the objective is no longer called on it, so the
cost of an iteration falls as rows converge.

Convergence test (per row): |grad f(x)|_inf <= grad_tol * scale, where ``grad_scale`` (N,)
gives each row's scale; without it the scale is max(1, |f(x)|), the relative test. The
relative test is scale-free in the objective's size but not in a constant added to it: a
caller whose objective carries a large constant (the planner's reward) passes a scale that
leaves the constant out.

``row_indexed``: when True the objective is called as ``objective(x, rows)`` with x (n, D)
holding only the rows ``rows`` (LongTensor (n,), positions in ``x0``), so it can pick the
per-row data it needs; when False it is called on the full (N, D) matrix with the stopped
rows held where they stopped, and only the wanted rows of its output are used.

Modules: :mod:`.result` (status codes, the result, the shared evaluator), :mod:`.line_search`
(per-row strong Wolfe and Armijo searches), :mod:`.lbfgs`, :mod:`.newton`.
"""

from unpred.planning.optimisers.lbfgs import lbfgs_maximise
from unpred.planning.optimisers.line_search import (
    LINE_SEARCHES,
    LineSearchResult,
    armijo,
    strong_wolfe,
)
from unpred.planning.optimisers.newton import (
    Hessian,
    autograd_hessian,
    damped_cholesky,
    newton_maximise,
)
from unpred.planning.optimisers.result import Objective, OptimResult, Status

__all__ = [
    "LINE_SEARCHES",
    "Hessian",
    "LineSearchResult",
    "Objective",
    "OptimResult",
    "Status",
    "armijo",
    "autograd_hessian",
    "damped_cholesky",
    "lbfgs_maximise",
    "newton_maximise",
    "strong_wolfe",
]
