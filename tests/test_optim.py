"""Batched L-BFGS and Newton: known optima, per-row independence, line-search conditions."""

import math

import pytest
import torch

from unpred.planning.optimisers import (
    Status,
    autograd_hessian,
    damped_cholesky,
    lbfgs_maximise,
    newton_maximise,
    strong_wolfe,
)
from unpred.utils.errors import ConfigError

F64 = torch.float64


def concave_quadratics(n: int = 4, dim: int = 12, seed: int = 0):
    """f_n(x) = -1/2 x^T A_n x + b_n^T x with condition numbers 1, 10, 100, ... per row."""
    gen = torch.Generator().manual_seed(seed)
    mats = []
    for i in range(n):
        q, _ = torch.linalg.qr(torch.randn(dim, dim, generator=gen, dtype=F64))
        mats.append(q @ torch.diag(torch.logspace(0, i, dim, dtype=F64)) @ q.T)
    a = torch.stack(mats)
    b = torch.randn(n, dim, generator=gen, dtype=F64)

    def f(x, rows=None):
        a_r = a if rows is None else a[rows]
        b_r = b if rows is None else b[rows]
        return -0.5 * torch.einsum("ni,nij,nj->n", x, a_r, x) + (b_r * x).sum(-1)

    return f, a, b, torch.linalg.solve(a, b[..., None])[..., 0]


def rosenbrock(x, rows=None):
    """Negated Rosenbrock; row n has stiffness 100 (even n) or 10 (odd n) by its row index."""
    stiff = 100.0 - 90.0 * (torch.arange(len(x)) % 2 if rows is None else rows % 2)
    return -((1 - x[:, 0]) ** 2 + stiff * (x[:, 1] - x[:, 0] ** 2) ** 2)


@pytest.mark.parametrize("line_search", ["strong_wolfe", "armijo"])
def test_quadratic_rows_reach_their_optimum(line_search):
    f, a, b, x_star = concave_quadratics()
    res = lbfgs_maximise(f, torch.zeros_like(b), line_search=line_search, max_iter=400)
    assert res.converged.all(), res.message
    grad = b - torch.einsum("nij,nj->ni", a, res.x)  # exact gradient, independent of autograd
    assert torch.allclose(res.grad_norm, grad.abs().amax(-1), rtol=1e-6, atol=1e-12)
    assert (grad.abs().amax(-1) / res.value.abs().clamp_min(1)).max() <= 1e-6
    # |x - x*| <= |g| / lambda_min, and lambda_min = 1 for every row
    assert ((res.x - x_star).norm(dim=-1) <= grad.norm(dim=-1) + 1e-12).all()
    # worse conditioning needs more iterations: the rows converge at different times
    assert res.iterations[0] < res.iterations[-1]
    assert torch.allclose(res.value, f(x_star), rtol=1e-9)


@pytest.mark.parametrize("row_indexed", [True, False])
def test_each_row_runs_as_if_alone_and_stops_moving(row_indexed):
    f, _, b, _ = concave_quadratics()
    calls: list[torch.Tensor] = []

    def objective(x, rows=None):
        calls.append(x.detach().clone() if rows is None else rows.clone())
        return f(x, rows)

    fn = objective if row_indexed else (lambda x: objective(x))
    x0 = torch.ones_like(b)
    together = lbfgs_maximise(fn, x0, row_indexed=row_indexed, max_iter=400)
    for i in range(len(b)):
        alone = lbfgs_maximise(lambda x, i=i: f(x, torch.tensor([i])), x0[i : i + 1])
        assert together.iterations[i] == alone.iterations[0]
        assert torch.allclose(together.x[i], alone.x[0], rtol=1e-10, atol=1e-12)
    first = int(together.iterations.argmin())
    stop = int(together.iterations[first])
    assert math.isnan(together.value_history[first, stop + 1 :].sum())
    if row_indexed:
        # a converged row is never evaluated again: its evaluations stop early
        evals = torch.zeros(len(b), dtype=torch.long)
        for rows in calls:
            evals[rows] += 1
        assert torch.equal(evals, together.evaluations)
        assert together.evaluations[first] < together.evaluations.max()
    else:
        # the full matrix is passed on, with the converged row frozen at its final point
        frozen = [x[first] for x in calls[-3:]]
        for x in frozen:
            assert torch.equal(x, together.x[first])


@pytest.mark.parametrize("line_search", ["strong_wolfe", "armijo"])
def test_rosenbrock_exercises_the_line_search(line_search):
    x0 = torch.tensor([[-1.2, 1.0], [-1.2, 1.0], [2.0, -1.0]], dtype=F64)
    res = lbfgs_maximise(rosenbrock, x0, line_search=line_search, max_iter=300)
    assert res.converged.all(), res.message
    assert torch.allclose(res.x, torch.ones_like(x0), atol=1e-5)
    assert (
        res.value_history.nan_to_num(-math.inf).diff(dim=1)[:, : res.iterations.min()] >= 0
    ).all()
    # the stiffer valley takes more work
    assert res.evaluations[0] > res.evaluations[1]


def test_strong_wolfe_conditions_hold_per_row():
    # phi(t) = F(x + t d) for F(x) = sum(x^4)/4 + x^2/2 along -grad, rows needing extrapolation
    # (tiny first step) and zoom (huge first step)
    x = torch.tensor([[1.0, -2.0], [3.0, 0.5], [0.2, 0.1]], dtype=F64)

    def value_grad(z):
        return (z**4 / 4 + z**2 / 2).sum(-1), z**3 + z

    f0, g0 = value_grad(x)
    d = -g0
    gtd0 = (g0 * d).sum(-1)
    t0 = torch.tensor([1e-4, 10.0, 1.0], dtype=F64)

    def evaluate(z, sub):
        return value_grad(z)

    ls = strong_wolfe(evaluate, x, f0, g0, d, gtd0, t0, max_evals=30)
    assert ls.ok.all()
    f_t, g_t = value_grad(x + ls.t[:, None] * d)
    assert torch.allclose(ls.f, f_t) and torch.allclose(ls.g, g_t)
    assert (f_t <= f0 + 1e-4 * ls.t * gtd0).all()
    assert ((g_t * d).sum(-1).abs() <= 0.9 * gtd0.abs()).all()


def test_line_search_failure_and_iteration_limit_are_reported():
    f, _, b, _ = concave_quadratics(n=2)

    def objective(x):
        out = f(x)
        return torch.where(torch.arange(len(x)) == 1, out + math.nan, out)

    res = lbfgs_maximise(objective, torch.zeros_like(b))
    assert res.status.tolist() == [Status.CONVERGED, Status.NON_FINITE]
    assert res.converged.tolist() == [True, False]
    hard, _, b4, _ = concave_quadratics(n=4)
    rows = torch.tensor([2, 3])  # condition numbers 100 and 1000
    short = lbfgs_maximise(lambda x: hard(x, rows), torch.zeros_like(b4[rows]), max_iter=2)
    assert (short.status == Status.MAX_ITER).all() and not short.converged.any()
    assert short.iterations.tolist() == [2, 2]
    assert short.message[0] == "maximum number of iterations reached"


def test_bad_options_raise_config_error():
    f, _, b, _ = concave_quadratics(n=1)
    with pytest.raises(ConfigError, match="line_search"):
        lbfgs_maximise(f, torch.zeros_like(b), line_search="wolfe")
    with pytest.raises(ConfigError, match="history"):
        lbfgs_maximise(f, torch.zeros_like(b), history=0)
    with pytest.raises(ConfigError, match="shape"):
        lbfgs_maximise(lambda x: x, torch.zeros_like(b))


def test_float32_start_is_solved_in_float64():
    f, _, b, x_star = concave_quadratics(n=2)
    res = lbfgs_maximise(lambda x: f(x), torch.zeros(b.shape, dtype=torch.float32))
    assert res.x.dtype == F64 and res.converged.all()


def test_autograd_hessian_matches_finite_differences():
    def f(x):
        return -torch.log(torch.exp(x).sum(-1)) * (1 + x[:, 0] ** 2) + torch.sin(x).prod(-1)

    x = torch.tensor([[0.3, -0.2, 0.5], [1.0, 0.1, -0.7]], dtype=F64)
    h = autograd_hessian(f)(x)

    def grad(z):
        z = z.clone().requires_grad_(True)
        return torch.autograd.grad(f(z).sum(), z)[0]

    eps = 1e-6
    for j in range(3):
        e = torch.zeros_like(x)
        e[:, j] = eps
        column = (grad(x + e) - grad(x - e)) / (2 * eps)
        assert torch.allclose(h[:, :, j], column, atol=1e-7)


def test_newton_solves_quadratics_in_one_step_and_rosenbrock():
    f, _, b, x_star = concave_quadratics()
    res = newton_maximise(f, torch.zeros_like(b))
    assert res.converged.all() and (res.iterations == 1).all()
    assert torch.allclose(res.x, x_star, atol=1e-9)
    # Rosenbrock is not concave away from its optimum: the damping must handle that
    x0 = torch.tensor([[-1.2, 1.0], [2.0, -1.0]], dtype=F64)
    ros = newton_maximise(rosenbrock, x0, max_iter=200)
    assert ros.converged.all(), ros.message
    assert torch.allclose(ros.x, torch.ones_like(x0), atol=1e-6)


@pytest.mark.parametrize("optimiser", [lbfgs_maximise, newton_maximise])
def test_a_gradient_scale_makes_the_stop_independent_of_a_constant(optimiser):
    f, a, b, x_star = concave_quadratics(n=3)
    scale = torch.full((3,), 2.0, dtype=F64)

    def lifted(x, rows=None):
        return f(x, rows) + 1e8

    plain = optimiser(f, torch.zeros_like(b), grad_tol=1e-8, grad_scale=scale)
    lift = optimiser(lifted, torch.zeros_like(b), grad_tol=1e-8, grad_scale=scale)
    assert plain.converged.all() and lift.converged.all()
    assert torch.allclose(lift.scaled_grad, lift.grad_norm / 2.0)
    assert (lift.grad_norm <= 2e-8).all()
    assert torch.allclose(lift.x, plain.x, atol=1e-7)
    relative = optimiser(lifted, torch.zeros_like(b), grad_tol=1e-8)
    assert torch.equal(relative.scaled_grad, relative.relative_grad)
    if optimiser is lbfgs_maximise:  # (Newton solves a quadratic exactly in one step)
        # the relative test accepts a gradient 1e8 / 2 times larger here
        assert (relative.grad_norm > 1e-3).any()
    with pytest.raises(ConfigError, match="grad_scale"):
        optimiser(f, torch.zeros_like(b), grad_scale=-scale)


def test_a_hessian_metric_turns_lbfgs_into_newton_on_quadratics():
    f, a, b, x_star = concave_quadratics()  # condition numbers up to 1000

    def hessian(x, rows):
        return -a[rows]

    plain = lbfgs_maximise(f, torch.zeros_like(b), grad_tol=1e-10, row_indexed=True)
    exact = lbfgs_maximise(
        f, torch.zeros_like(b), hessian, grad_tol=1e-10, row_indexed=True, precondition_after=0
    )
    assert exact.converged.all() and (exact.iterations == 1).all()
    assert torch.allclose(exact.x, x_star, atol=1e-9)
    assert (plain.iterations[1:] > 10).all()
    # after 3 plain iterations the metric arrives and the next step is exact
    late = lbfgs_maximise(
        f, torch.zeros_like(b), hessian, grad_tol=1e-10, row_indexed=True, precondition_after=3
    )
    assert (late.iterations[1:] == 4).all()
    # a useless metric (zero curvature: a step 1e10 times the gradient) is dropped
    bad = lbfgs_maximise(
        lambda x: f(x),
        torch.zeros_like(b),
        lambda x: torch.zeros(*x.shape, x.shape[1], dtype=F64),
        grad_tol=1e-10,
        precondition_after=0,
        max_iter=400,
    )
    assert bad.converged.all() and torch.allclose(bad.x, x_star, atol=1e-6)
    with pytest.raises(ConfigError, match="precondition"):
        lbfgs_maximise(f, torch.zeros_like(b), hessian, precondition_every=-1)


def test_damped_cholesky_shifts_only_indefinite_rows():
    f, a, _, _ = concave_quadratics(n=2, dim=5)
    h = -a.clone()
    h[1, 0, 0] = 50.0  # indefinite
    chol = damped_cholesky(h)
    assert torch.allclose(chol[0] @ chol[0].T, a[0], atol=1e-10)  # -H exactly
    shift = chol[1] @ chol[1].T + h[1]
    lam = shift.diagonal().mean()
    assert lam > 0 and torch.allclose(shift, lam * torch.eye(5, dtype=F64), atol=1e-8)
    assert torch.linalg.eigvalsh(-h[1] + lam * torch.eye(5, dtype=F64)).min() > 0
