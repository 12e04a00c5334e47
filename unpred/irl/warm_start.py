"""Where a fit starts when a model nested in it has been fitted on the same demonstrations
(``irl.warm_start``, docs/method/irl.md).

The paper's likelihood is strictly concave in theta, so its maximiser over theta >= 0 does not
depend on where the solver starts; the start decides only how many iterations it takes. A
model whose features contain a fitted model's (the unpredictability-aware model and its
placebo contain the baseline's) starts from that model's weights with 0 on its other
features: there every demonstration the smaller model kept is negative definite, so the
solve needs no regulariser, and it is usually a few Newton steps from the optimum (4 instead
of 17 on the default synthetic world).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from unpred.utils.errors import ConfigError

WARM_STARTS = ("nested", "none")
"""``nested``: from the largest fitted model nested in this one; ``none``: from
``irl.theta_init`` (all ones by default), as every fit did before."""


def check_warm_start(value: str, where: str = "irl.warm_start") -> str:
    if value not in WARM_STARTS:
        raise ConfigError(f"{where}={value!r}; expected one of {WARM_STARTS}")
    return value


def nested_start(
    features: Sequence[str], fitted: Mapping[str, tuple[Sequence[str], Mapping[str, Any]]]
) -> tuple[str, list[float]] | None:
    """(donor name, start theta (p,)) for a model with ``features``, or None.

    ``fitted``: name -> (features, result as ``IRLResult.to_dict()``) of the models fitted so
    far on the same demonstrations. A donor's features are a proper subset of ``features``,
    its fit converged without the regulariser (theta_r = 0) and its weights are not all 0;
    of several, the one with the most features (the first of them in ``fitted``'s order).
    The start carries the donor's weights on its features and 0 on the others.
    """
    best: tuple[str, Sequence[str], Mapping[str, Any]] | None = None
    wanted = set(features)
    for name, (donor_features, result) in fitted.items():
        donor = set(donor_features)
        if not (donor < wanted) or result.get("status") != "converged":
            continue
        theta = result.get("theta") or []
        if result.get("theta_r") != 0.0 or len(theta) != len(donor_features):
            continue
        if not all(v is not None and v >= 0 for v in theta) or sum(theta) <= 0:
            continue
        if best is None or len(donor) > len(best[1]):
            best = (name, donor_features, result)
    if best is None:
        return None
    name, donor_features, result = best
    weight = dict(zip(donor_features, result["theta"], strict=True))
    return name, [float(weight.get(f, 0.0)) for f in features]
