"""CS-LSTM module, NLL and metrics: known answers against torch.distributions and by hand."""

import math

import pytest
import torch
from torch.distributions import MultivariateNormal

from unpred.predictor.accuracy import (
    HorizonMetrics,
    bivariate_nll,
    constant_velocity,
    horizon_steps,
    masked_mse,
    mixture_nll,
    softmax_bce,
)
from unpred.predictor.cslstm import CSLSTM, CSLSTMConfig
from unpred.utils.errors import ConfigError
from unpred.utils.options import build

TINY = CSLSTMConfig(
    input_embedding=8, encoder_size=16, dyn_embedding=8, soc_conv=8, conv_3x1=4, decoder_size=16
)


def _random_gaussians(shape, generator):
    mu = torch.randn(*shape, 2, generator=generator, dtype=torch.float64)
    sigma = torch.rand(*shape, 2, generator=generator, dtype=torch.float64) * 2 + 0.1
    rho = torch.rand(*shape, 1, generator=generator, dtype=torch.float64) * 1.9 - 0.95
    return torch.cat((mu, sigma, rho), dim=-1)


def _mvn(pred):
    sx, sy, rho = pred[..., 2], pred[..., 3], pred[..., 4]
    cov = torch.stack(
        (torch.stack((sx**2, rho * sx * sy), -1), torch.stack((rho * sx * sy, sy**2), -1)), -2
    )
    return MultivariateNormal(pred[..., :2], covariance_matrix=cov)


def test_bivariate_nll_is_the_normal_log_density():
    g = torch.Generator().manual_seed(0)
    pred = _random_gaussians((50,), g)
    target = torch.randn(50, 2, generator=g, dtype=torch.float64) * 2
    expected = -_mvn(pred).log_prob(target)
    torch.testing.assert_close(bivariate_nll(pred, target), expected, rtol=1e-10, atol=1e-10)


def test_mixture_nll_matches_a_weighted_sum_of_densities():
    g = torch.Generator().manual_seed(1)
    pred = _random_gaussians((4, 6, 3), g)  # (B, C, F)
    log_prob = torch.log_softmax(torch.randn(4, 6, generator=g, dtype=torch.float64), dim=1)
    target = torch.randn(4, 3, 2, generator=g, dtype=torch.float64)
    density = (log_prob[:, :, None].exp() * _mvn(pred).log_prob(target[:, None]).exp()).sum(1)
    torch.testing.assert_close(mixture_nll(pred, log_prob, target), -density.log())


def test_reference_sizes_and_shapes():
    config = CSLSTMConfig()
    assert (config.soc_embedding, config.context_size, config.num_classes) == (80, 112, 6)
    net = CSLSTM(config)
    assert net.dec_lstm.input_size == 117 and net.dec_lstm.hidden_size == 128
    b, e = 5, 7
    hist, nbrs = torch.randn(b, 16, 2), torch.randn(e, 16, 2)
    nbr_index = torch.tensor([0, 5, 38, 39, 77, 100, 194])
    lat = torch.nn.functional.one_hot(torch.arange(b) % 3, 3).float()
    lon = torch.nn.functional.one_hot(torch.arange(b) % 2, 2).float()
    pred, lat_logits, lon_logits = net(hist, nbrs, nbr_index, lat, lon)
    assert pred.shape == (b, 25, 5) and lat_logits.shape == (b, 3) and lon_logits.shape == (b, 2)
    assert (pred[..., 2:4] > 0).all() and (pred[..., 4].abs() < 1).all()
    all_pred, log_prob = net.predict(hist, nbrs, nbr_index)
    assert all_pred.shape == (b, 6, 25, 5)
    torch.testing.assert_close(torch.logsumexp(log_prob, 1), torch.zeros(b), atol=1e-6, rtol=0)
    # Class lon * 3 + lat of decode_all is the teacher-forced decode of that manoeuvre.
    cls = (torch.arange(b) % 2) * 3 + torch.arange(b) % 3
    torch.testing.assert_close(all_pred[torch.arange(b), cls], pred)


def test_manoeuvre_free_variant():
    net = CSLSTM(CSLSTMConfig(use_maneuvers=False))
    assert net.dec_lstm.input_size == 112
    pred, log_prob = net.predict(
        torch.randn(3, 16, 2), torch.randn(0, 16, 2), torch.zeros(0, dtype=torch.long)
    )
    assert pred.shape == (3, 1, 25, 5) and torch.equal(log_prob, torch.zeros(3, 1))


def test_short_decode_equals_the_start_of_the_full_one():
    net = CSLSTM(TINY)
    ctx, vel = torch.randn(4, TINY.context_size), torch.randn(4, 2)
    lat, lon = torch.eye(3)[[0, 1, 2, 0]], torch.eye(2)[[0, 1, 1, 0]]
    full = net.decode(ctx, vel, lat, lon)
    torch.testing.assert_close(net.decode(ctx, vel, lat, lon, steps=3), full[:, :3])


def test_cv_residual_adds_constant_velocity_to_the_means():
    torch.manual_seed(0)
    net = CSLSTM(TINY)
    plain = CSLSTM(CSLSTMConfig(**{**TINY.to_dict(), "cv_residual": False}))
    plain.load_state_dict(net.state_dict())
    hist = torch.cumsum(torch.full((2, 16, 2), 0.5), dim=1)
    hist = hist - hist[:, -1:]
    args = (hist, torch.randn(0, 16, 2), torch.zeros(0, dtype=torch.long))
    with_cv, _ = net.predict(*args)
    without, _ = plain.predict(*args)
    cv = constant_velocity(hist, 25)
    torch.testing.assert_close(with_cv[..., :2], without[..., :2] + cv[:, None])
    torch.testing.assert_close(with_cv[..., 2:], without[..., 2:])


def test_social_tensor_puts_each_neighbour_in_its_cell():
    net = CSLSTM(TINY)
    b = 2
    target_enc = torch.randn(b, 16)
    nbr_enc = torch.randn(3, 16)
    # Sample 0: left lane cell 0 and own lane cell 12; sample 1: right lane cell 6.
    cells = [(0, 0, 0), (0, 1, 12), (1, 2, 6)]
    nbr_index = torch.tensor([s * 39 + lane * 13 + cell for s, lane, cell in cells])
    soc = torch.zeros(b, 16, 13, 3)  # (B, enc, cells, lanes), built by hand
    for k, (s, lane, cell) in enumerate(cells):
        soc[s, :, cell, lane] = nbr_enc[k]
    pooled = net.soc_maxpool(net.act(net.conv_3x1(net.act(net.soc_conv(soc)))))
    expected = torch.cat((pooled.reshape(b, -1), net.act(net.dyn_emb(target_enc))), 1)
    torch.testing.assert_close(net.context(target_enc, nbr_enc, nbr_index), expected)


def test_overfits_one_small_batch():
    torch.manual_seed(0)
    net = CSLSTM(CSLSTMConfig(cv_residual=False))
    b = 8
    hist = torch.randn(b, 16, 2).cumsum(1)
    hist = hist - hist[:, -1:]
    fut = torch.randn(b, 25, 2).cumsum(1)
    lat, lon = torch.eye(3)[torch.arange(b) % 3], torch.eye(2)[torch.arange(b) % 2]
    nbrs, idx = torch.randn(4, 16, 2), torch.tensor([0, 50, 100, 200])
    mask = torch.ones(b, 25, dtype=torch.bool)
    mask[0, 10:] = False  # a short future: its missing points must not count
    fut[0, 10:] = 1e3
    opt = torch.optim.Adam(net.parameters(), lr=5e-3)
    losses = []
    for _ in range(200):
        pred, _, _ = net(hist, nbrs, idx, lat, lon)
        loss = masked_mse(pred[..., :2], fut, mask)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.05 * losses[0], (losses[0], losses[-1])


def test_constant_velocity_extrapolates_the_last_interval():
    hist = torch.tensor([[[0.0, -2.0], [0.1, -1.0], [0.0, 0.0]]])
    cv = constant_velocity(hist, 3)
    torch.testing.assert_close(cv, torch.tensor([[[-0.1, 1.0], [-0.2, 2.0], [-0.3, 3.0]]]))


def test_horizon_metrics_known_answer():
    metrics = HorizonMetrics(future_len=10, rate_hz=5.0)
    target = torch.zeros(2, 10, 2)
    mean = torch.zeros(2, 10, 2)
    mean[0, :, 0] = 3.0  # error 3 m everywhere for sample 0
    mean[1, :, 1] = 4.0  # error 4 m for sample 1, whose future stops after 1 s
    mask = torch.ones(2, 10, dtype=torch.bool)
    mask[1, 5:] = False
    nll = torch.full((2, 10), 2.0)
    metrics.update(mean, torch.zeros_like(mean), nll, target, mask)
    out = metrics.compute()
    assert horizon_steps(5.0, 10) == {1: 4, 2: 9}
    assert out["rmse_1s"].item() == pytest.approx(math.sqrt((9 + 16) / 2))
    assert out["rmse_2s"].item() == pytest.approx(3.0)
    assert out["cv_rmse_1s"].item() == 0.0 and out["nll"].item() == pytest.approx(2.0)


def test_bad_model_config_is_a_config_error():
    with pytest.raises(ConfigError, match="grid_lanes=5"):
        build(CSLSTMConfig, {"grid_lanes": 5}, "predictor.model")
    with pytest.raises(ConfigError, match="predictor.model.hidden"):
        build(CSLSTMConfig, {"hidden": 3}, "predictor.model")


def test_sparse_context_equals_the_dense_one():
    torch.manual_seed(0)
    net = CSLSTM(CSLSTMConfig())
    b, u = 4, 9
    enc = torch.randn(u, 64)
    target = torch.tensor([0, 1, 2, 3])
    nbr_tap = torch.tensor([4, 5, 6, 7, 8, 4, 1])  # history 4 sits in two grids, 1 is a target
    nbr_query = torch.tensor([0, 0, 0, 1, 2, 3, 3])
    nbr_cell = torch.tensor([0, 12, 20, 38, 6, 14, 26])  # edge rows 0 and 12 of the 13
    dense = net.context(enc[target], enc[nbr_tap], nbr_query * 39 + nbr_cell)
    taps = net.tap_projections(enc)
    sparse = net.context_sparse(enc[target], taps, nbr_tap, nbr_query, nbr_cell)
    torch.testing.assert_close(sparse, dense, atol=1e-5, rtol=1e-5)
    assert b == dense.shape[0]


def test_softmax_bce_is_the_reference_bce_of_the_softmax():
    g = torch.Generator().manual_seed(2)
    logits = torch.randn(7, 3, generator=g, dtype=torch.float64) * 2
    labels = torch.randint(0, 3, (7,), generator=g)
    probs, y = torch.softmax(logits, 1), torch.nn.functional.one_hot(labels, 3).to(logits)
    expected = torch.nn.functional.binary_cross_entropy(probs, y)
    torch.testing.assert_close(softmax_bce(logits, labels), expected, rtol=1e-12, atol=1e-12)
    # Lighter than the cross-entropy: each sample's -log p(true) is shared with C classes.
    assert softmax_bce(logits, labels) < torch.nn.functional.cross_entropy(logits, labels)
    # Saturated logits stay finite where log(1 - softmax) would be log(0).
    hard = torch.tensor([[60.0, -60.0, 0.0]], dtype=torch.float64)
    value = softmax_bce(hard, torch.tensor([1]))
    assert torch.isfinite(value) and value.item() == pytest.approx(120.0 / 3 + 60.0 / 3, rel=1e-6)


def test_softmax_bce_gradient_matches_finite_differences():
    g = torch.Generator().manual_seed(3)
    logits = torch.randn(5, 3, generator=g, dtype=torch.float64, requires_grad=True)
    labels = torch.randint(0, 3, (5,), generator=g)
    assert torch.autograd.gradcheck(lambda x: softmax_bce(x, labels), (logits,))
