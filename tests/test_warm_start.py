"""Nested warm starts of the paper's fit (unpred.irl.warm_start): the donor chosen, the start
built from it, and the same optimum as a cold fit in fewer iterations."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scenario_factory import lane_change_batch

from unpred.irl import IRLConfig, fit_irl
from unpred.irl.estimator import EstimatorConfig
from unpred.irl.warm_start import nested_start
from unpred.reward.derivatives import feature_derivatives
from unpred.reward.dynamics import rollout
from unpred.reward.features import FEATURE_NAMES, FeatureConfig, FeatureNormaliser, compute_features
from unpred.utils.errors import ConfigError

BASE = FEATURE_NAMES[:5]
ALL = FEATURE_NAMES[:7]


def _result(theta, status="converged", theta_r=0.0):
    return {"status": status, "theta": list(theta), "theta_r": theta_r}


def test_the_start_carries_the_largest_nested_model_and_zeros_elsewhere():
    small = ("phi_a", "phi_j")
    fitted = {
        "small": (small, _result([1.0, 2.0])),
        "baseline": (BASE, _result([1.0, 2.0, 3.0, 4.0, 5.0])),
    }
    name, theta = nested_start(ALL, fitted)
    assert name == "baseline"
    assert theta == [1.0, 2.0, 3.0, 4.0, 5.0, 0.0, 0.0]
    # Features in another order: the weights follow the names.
    name, theta = nested_start(tuple(reversed(ALL)), fitted)
    assert theta == [0.0, 0.0, 5.0, 4.0, 3.0, 2.0, 1.0]


@pytest.mark.parametrize(
    "donor",
    [
        (ALL, _result([1.0] * 7)),  # not a proper subset: same features, maybe other z
        (BASE, _result([1.0] * 5, status="not_converged")),
        (BASE, _result([1.0] * 5, theta_r=0.3)),  # its demonstrations needed the regulariser
        (BASE, _result([0.0] * 5)),
        (("phi_a", "not_in_model"), _result([1.0, 1.0])),
    ],
)
def test_no_start_from_a_donor_that_is_not_a_converged_nested_fit(donor):
    assert nested_start(ALL, {"other": donor}) is None


def test_an_unknown_warm_start_is_refused():
    with pytest.raises(ConfigError, match="irl.warm_start"):
        EstimatorConfig(warm_start="previous")


def test_a_nested_start_reaches_the_cold_optimum_in_fewer_iterations():
    # Hand-made lane changes as demonstrated (not drawn from the model), 7 features: the cold
    # fit starts from all ones (12 Newton iterations here), the warm one at the baseline's
    # optimum, where every demonstration is negative definite.
    torch.manual_seed(0)
    k, n = 70, 40
    scene = lane_change_batch(n=n, k=k, seed=0)
    config = FeatureConfig()
    human = scene.ego_actions
    normaliser = FeatureNormaliser.fit(
        compute_features(rollout(scene.ego_states[:, 0], human), human, scene, config)
    )
    G, Hs = feature_derivatives(scene, human, config, normaliser, ALL)
    base = fit_irl(G[:, :5].contiguous(), Hs[:, :5].contiguous(), IRLConfig(), list(BASE))
    assert base.converged and base.theta_r == 0.0
    name, start = nested_start(ALL, {"baseline": (BASE, base.to_dict())})
    cold = fit_irl(G, Hs, IRLConfig(), list(ALL))
    warm = fit_irl(G, Hs, IRLConfig(theta_init=start), list(ALL))
    assert cold.converged and warm.converged
    assert warm.n_regularised_initial == 0
    assert warm.regularisation == "none needed"
    assert warm.iterations < cold.iterations / 2, (warm.iterations, cold.iterations)
    theta_cold, theta_warm = np.array(cold.theta), np.array(warm.theta)
    assert np.abs(theta_warm - theta_cold).max() <= 1e-6 * np.abs(theta_cold).max()
    assert warm.log_likelihood == pytest.approx(cold.log_likelihood, rel=1e-10)
