"""The seven lane-change reward features of docs/method/features.md and their min-max normalisation.

Notation: N scenarios, K steps, M = 4 neighbour slots (``NEIGHBOUR_SLOTS`` of
``unpred.data.scenarios``). Feature step k = 0..K-1 is evaluated on the state
x_{k+1} = (x, y, psi) reached by action u_k = (v, omega), with the neighbours at step k+1:

1. phi_d  = -exp(d / w)                                    d = |signed distance to target line|
2. phi_v  = -(v - v_d)^2
3. phi_a  = -omega^2
4. phi_p  = -sum_{i in preceding} h1(a_i) exp(-|p - p_i|^2 / (t_p^2 s(v)^2))
5. phi_f  = -h2 exp(-|p_f - p|^2 / (t_f^2 max(v_f, floor)^2))   f = target-lane follower
6. phi_pz = -sum_{i in preceding} h1(a_i) exp(-(|p - p_i|^2 - c_p z_i^2) / (t_p^2 s(v)^2))
7. phi_fz = -h2 exp(-(|p_f - p|^2 - c_f z_f^2) / (t_f^2 max(v_f, floor)^2))

with h1(a) = exp(-c |a|) on |a| <= pi/2 (0 behind), a = angle from the ego heading to
p_i - p in (-pi, pi], h2 = d^2 / w^2, and s(v) the ego speed kept above a floor. A masked
neighbour contributes 0.

Two forms (``FeatureConfig.form``):
- "paper": exactly the paper's |d|, |a|, step gate and s(v) = max(|v|, floor); kinks at
  d = 0, a = 0, |a| = pi/2 and |v| = floor.
- "smooth" (default): |t| -> sqrt(t^2 + eps^2) - eps (equal to 0 at 0, within eps of |t|),
  the step gate -> a logistic sigmoid((pi/2 - |a|) / gate_width), s(v) = sqrt(v^2 + floor^2).
  It is C-infinity everywhere except where a neighbour is exactly behind the ego
  (a = +-pi, the branch cut of atan2), where the gate is below 1e-6 and the term negligible.
h2 uses d^2 = (signed distance)^2 in both forms: that is the paper's value and already smooth.

How z shrinks the squared gap r = |p - p_i|^2 in phi_pz / phi_fz (``FeatureConfig.z_shrink``,
s = c z^2):
- "subtract" (the paper's): r - s. Where s exceeds r (a neighbour closer than sqrt(c) z) the
  exponent is positive and grows like 1 / s(v)^2; at crawling speeds with a large z it
  overflows (``FeatureNormaliser.fit`` refuses such values).
- "ratio" (default): r^2 / (r + s) = r - s r / (r + s). Equal to r at z = 0 and to
  r - s + O(s^2 / r) for far cars, in [0, r] always (so phi_pz is bounded by its value at
  contact), increasing in r with derivative (r^2 + 2 r s) / (r + s)^2 > 0 and curvature
  2 s^2 / (r + s)^3 > 0 that are smooth everywhere: the feature keeps pushing the ego away
  from a close unpredictable car.
- "floor": r - s floored softly at 0 (a softplus of width ``eps_gap2``), the earlier smooth
  form. Inside the radius sqrt(c) z it is flat (derivative ~ 0 in the distance) and at the
  radius its curvature spikes; kept to reproduce earlier results.

``z_features`` chooses the parametrisation of the two z features: "paper" (phi_pz, phi_fz as
above) or "increment" (phi_pz - phi_p and phi_fz - phi_f, under the same names): since phi_pz
contains phi_p, theta_p phi_p + theta_pz phi_pz = (theta_p + theta_pz) phi_p + theta_pz
(phi_pz - phi_p), and with theta >= 0 the paper's form caps the weight of the z increment by the
total weight on proximity. The increments are 0 where z = 0, so no weight on them can stand in
for theta_p.

The feature code is written on arbitrary leading dims (...) so that the same function runs on
(N, K), on flattened points and under ``torch.func.vmap`` (see ``unpred.reward.derivatives``).
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass
from typing import Any, NamedTuple

import torch

from unpred.data.scenarios import PRECEDING_SLOTS, TARGET_FOLLOWER_SLOT, ScenarioBatch
from unpred.utils.errors import ConfigError, DataError

log = logging.getLogger(__name__)

FEATURE_NAMES = ("phi_d", "phi_v", "phi_a", "phi_p", "phi_f", "phi_pz", "phi_fz")
BASELINE_FEATURES = FEATURE_NAMES[:5]
UNPREDICTABILITY_FEATURES = FEATURE_NAMES
FORMS = ("smooth", "paper")
Z_SHRINKS = ("ratio", "subtract", "floor")
Z_FEATURES = ("paper", "increment")


@dataclass(frozen=True)
class FeatureConfig:
    """Hyperparameters of the features (docs/method/features.md, swept in docs/method/sweeps.md).
    Units: metres, seconds.

    Defaults, for highway speeds of 5-30 m/s and z of 0.05-2 m:
    - t_p, t_f = 1.0 s: the proximity terms are exp(-(gap / (t v))^2), so a gap of one second
      of travel scores e^-1 and two seconds e^-4: the usual 1-2 s time-headway range.
    - c = 1.0 /rad: a car 20 m ahead in the next lane (a ~ 0.18 rad) keeps h1 ~ 0.83,
      one at 45 degrees 0.46.
    - c_p, c_f = 3e5 m^2/m^2: z from a 0.2 s look-back is centimetres, and c z^2 shrinks
      squared gaps of hundreds of m^2 (a 1 s gap at 25 m/s is 625 m^2): at 3e5, z = 0.02 m
      weighs 120 m^2, z = 0.05 m 750 m^2, so only clearly unpredictable neighbours look
      closer. In the synthetic worlds the predictor's z averages 0.032 m for steady
      neighbours and 0.040-0.052 m for erratic ones; at the former default 2e4 phi_pz was
      within 3-8 % of phi_p there, and a reward-form effect planted on that z was absorbed
      by theta_p (the effect test found nothing planted). 3e5 is the calibrated value: the
      effect test's power and false-positive rate are measured there (docs/selfcheck.md,
      "Calibration"). The paper gives no value; ``method=paper`` sets 2e4, which its
      subtracted gap tolerates (it overflows at 3e5 when crawling).
    - speed_floor = 0.5 m/s keeps t^2 s(v)^2 away from 0 in stopped traffic.
    - eps_distance = 0.1 m, eps_angle = 0.05 rad: the smooth |.| differs from |.| by less
      than eps; gate_width = 0.1 rad: the logistic gate goes from 0.83 to 0.17 over
      pi/2 -+ 0.16 rad.
    - z_shrink = "ratio": how c z^2 shrinks the squared gap (module docstring); "subtract" is
      the paper's formula (use it with the paper form, ``features=paper``), "floor" the earlier
      soft floor at 0.
    - eps_gap2 = 1 m^2 (z_shrink "floor" only): the width of the softplus floor; beyond
      20 eps_gap2 the floor is the identity.
    - z_features = "paper": phi_pz, phi_fz as in the paper; "increment" gives phi_pz - phi_p
      and phi_fz - phi_f (module docstring).
    """

    t_p: float = 1.0
    t_f: float = 1.0
    c: float = 1.0
    c_p: float = 3.0e5
    c_f: float = 3.0e5
    speed_floor: float = 0.5
    form: str = "smooth"
    eps_distance: float = 0.1
    eps_angle: float = 0.05
    gate_width: float = 0.1
    z_shrink: str = "ratio"
    eps_gap2: float = 1.0
    z_features: str = "paper"

    def __post_init__(self) -> None:
        choices = {"form": FORMS, "z_shrink": Z_SHRINKS, "z_features": Z_FEATURES}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ConfigError(
                    f"features.{name} must be one of {allowed}, got {getattr(self, name)!r}"
                )
        positive = ("t_p", "t_f", "speed_floor", "eps_distance", "eps_angle", "gate_width")
        for name in (*positive, "eps_gap2"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"features.{name} must be > 0, got {getattr(self, name)}")
        for name in ("c", "c_p", "c_f"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"features.{name} must be >= 0, got {getattr(self, name)}")

    @property
    def smooth(self) -> bool:
        return self.form == "smooth"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def feature_indices(features: tuple[str, ...] | list[str]) -> list[int]:
    """Positions of ``features`` in ``FEATURE_NAMES``; ConfigError for unknown or repeated."""
    unknown = [f for f in features if f not in FEATURE_NAMES]
    if unknown:
        raise ConfigError(f"unknown features {unknown}; known: {list(FEATURE_NAMES)}")
    if len(set(features)) != len(features) or not features:
        raise ConfigError(f"features must be a non-empty list without repeats, got {features}")
    return [FEATURE_NAMES.index(f) for f in features]


class StepContext(NamedTuple):
    """Scene data at the feature steps, on leading dims (...) = (N, K), or () under vmap.

    neighbour_pos (..., M, 2), neighbour_speed (..., M), neighbour_mask (..., M) bool,
    z (..., M), target_line (..., 2) = (a, b) of x = a + b y, lane_width (...),
    desired_speed (...).
    """

    neighbour_pos: torch.Tensor
    neighbour_speed: torch.Tensor
    neighbour_mask: torch.Tensor
    z: torch.Tensor
    target_line: torch.Tensor
    lane_width: torch.Tensor
    desired_speed: torch.Tensor


def step_context(scene: ScenarioBatch, dtype: torch.dtype = torch.float64) -> StepContext:
    """The scene at steps 1..K (the states features are evaluated on), leading dims (N, K)."""
    _check_scene(scene)
    n, k = scene.num_scenarios, scene.horizon

    def per_step(t: torch.Tensor) -> torch.Tensor:  # (N, M, K+1, ...) -> (N, K, M, ...)
        return t[:, :, 1:].transpose(1, 2)

    def per_scenario(t: torch.Tensor) -> torch.Tensor:  # (N, ...) -> (N, K, ...)
        return t.unsqueeze(1).expand(n, k, *t.shape[1:])

    return StepContext(
        neighbour_pos=per_step(scene.neighbour_pos).to(dtype),
        neighbour_speed=per_step(scene.neighbour_speed).to(dtype),
        neighbour_mask=per_step(scene.neighbour_mask).bool(),
        z=per_step(scene.z).to(dtype),
        target_line=per_scenario(scene.target_line).to(dtype),
        lane_width=per_scenario(scene.lane_width).to(dtype),
        desired_speed=per_scenario(scene.desired_speed).to(dtype),
    )


def _check_scene(scene: ScenarioBatch) -> None:
    """Values that would make the features meaningless, located by scenario (row)."""
    bad = torch.nonzero(~(scene.lane_width > 0)).flatten()
    if bad.numel():
        raise DataError(
            f"lane width must be positive, got {scene.lane_width[bad[0]].item()}",
            row=int(bad[0]) + 1,
            column="lane_width",
        )
    present = scene.neighbour_mask.bool()
    for name in ("neighbour_pos", "neighbour_speed", "z"):
        values = getattr(scene, name)
        mask = present if values.dim() == present.dim() else present.unsqueeze(-1)
        bad = torch.nonzero(mask & ~torch.isfinite(values))
        if bad.numel():
            raise DataError(
                f"non-finite {name} of a present neighbour", row=int(bad[0, 0]) + 1, column=name
            )


def compute_features(
    states: torch.Tensor, actions: torch.Tensor, scene: ScenarioBatch, config: FeatureConfig
) -> torch.Tensor:
    """Raw (unnormalised) features of each step.

    Args:
        states: (N, K, 3) states x_1..x_K (e.g. ``rollout(scene.ego_states[:, 0], actions)``).
        actions: (N, K, 2) actions u_0..u_{K-1}.
        scene: the N scenarios (neighbours at steps 1..K are used).
        config: feature hyperparameters and form.

    Returns:
        (N, K, 7) features in ``FEATURE_NAMES`` order; entry k is phi(x_{k+1}, u_k).
    """
    n, k = scene.num_scenarios, scene.horizon
    assert states.shape == (n, k, 3), f"states {tuple(states.shape)} != {(n, k, 3)}"
    assert actions.shape == (n, k, 2), f"actions {tuple(actions.shape)} != {(n, k, 2)}"
    ctx = step_context(scene.to(states.device), states.dtype)
    return features_at(states, actions, ctx, config)


def features_at(
    states: torch.Tensor, actions: torch.Tensor, ctx: StepContext, config: FeatureConfig
) -> torch.Tensor:
    """Features on states (..., 3) and actions (..., 2) with ``ctx`` on the same dims: (..., 7)."""
    x, y, psi = states.unbind(-1)
    v, omega = actions.unbind(-1)
    signed = _signed_lane_distance(x, y, ctx.target_line)
    d = _abs(signed, config.eps_distance, config.smooth)
    phi_d = -torch.exp(d / ctx.lane_width)
    phi_v = -((v - ctx.desired_speed) ** 2)
    phi_a = -(omega**2)

    mask = ctx.neighbour_mask
    # Masked slots get a harmless constant offset and z = 0 before any arithmetic, so that
    # neither the value nor a derivative of the discarded branch can be inf or nan.
    dx = torch.where(mask, ctx.neighbour_pos[..., 0] - x.unsqueeze(-1), 1.0)
    dy = torch.where(mask, ctx.neighbour_pos[..., 1] - y.unsqueeze(-1), 0.0)
    z = torch.where(mask, ctx.z, 0.0)
    gap2 = dx**2 + dy**2  # (..., M)

    pre = list(PRECEDING_SLOTS)
    gate = _front_gate(dx[..., pre], dy[..., pre], psi.unsqueeze(-1), config)
    spread_p = (config.t_p * _floor_speed(v, config.speed_floor, config.smooth)) ** 2
    spread_p = spread_p.unsqueeze(-1)
    mask_p = mask[..., pre]
    near_p = torch.exp(-gap2[..., pre] / spread_p)
    shrink_p = config.c_p * z[..., pre] ** 2
    near_pz = torch.exp(-_effective_gap2(gap2[..., pre], shrink_p, config) / spread_p)
    phi_p = -torch.where(mask_p, gate * near_p, 0.0).sum(-1)
    phi_pz = -torch.where(mask_p, gate * near_pz, 0.0).sum(-1)

    f = TARGET_FOLLOWER_SLOT
    h2 = signed**2 / ctx.lane_width**2
    # The follower's speed is data, not a decision variable: the exact floor suffices.
    speed_f = _floor_speed(ctx.neighbour_speed[..., f], config.speed_floor, smooth=False)
    spread_f = (config.t_f * speed_f) ** 2
    near_f = torch.exp(-gap2[..., f] / spread_f)
    shrink_f = config.c_f * z[..., f] ** 2
    near_fz = torch.exp(-_effective_gap2(gap2[..., f], shrink_f, config) / spread_f)
    phi_f = -torch.where(mask[..., f], h2 * near_f, 0.0)
    phi_fz = -torch.where(mask[..., f], h2 * near_fz, 0.0)
    if config.z_features == "increment":
        phi_pz, phi_fz = phi_pz - phi_p, phi_fz - phi_f
    return torch.stack([phi_d, phi_v, phi_a, phi_p, phi_f, phi_pz, phi_fz], dim=-1)


def _effective_gap2(
    gap2: torch.Tensor, shrink: torch.Tensor, config: FeatureConfig
) -> torch.Tensor:
    """The squared gap (...) shrunk by c z^2 (...) as ``config.z_shrink`` says (module doc)."""
    if config.z_shrink == "ratio":
        # r - s r / (r + s); the denominator is replaced where s = 0 so that r = s = 0 (a car
        # at contact with z = 0) gives r, not 0 / 0, in the value and in every derivative.
        denominator = torch.where(shrink > 0, gap2 + shrink, 1.0)
        return gap2 - gap2 * shrink / denominator
    effective = gap2 - shrink
    if config.z_shrink == "subtract":
        return effective
    # softplus with beta = 1/eps returns its input exactly beyond 20 eps: no change at the
    # usual gaps, and no exp(+large / v^2) overflow when c z^2 exceeds the squared gap.
    return torch.nn.functional.softplus(effective, beta=1.0 / config.eps_gap2, threshold=20.0)


def _signed_lane_distance(x: torch.Tensor, y: torch.Tensor, line: torch.Tensor) -> torch.Tensor:
    """Signed perpendicular distance (...) from (x, y) to the line x = a + b y, line (..., 2)."""
    a, b = line[..., 0], line[..., 1]
    return (x - a - b * y) / torch.sqrt(1.0 + b**2)


def _abs(t: torch.Tensor, eps: float, smooth: bool) -> torch.Tensor:
    """|t|, or its smooth version sqrt(t^2 + eps^2) - eps (0 at 0, within eps of |t|)."""
    if smooth:
        return torch.sqrt(t**2 + eps**2) - eps
    return t.abs()


def _floor_speed(v: torch.Tensor, floor: float, smooth: bool) -> torch.Tensor:
    """A speed for the denominators, never below ``floor``: max(|v|, floor) or sqrt(v^2+floor^2).

    The smooth floor differs from |v| by less than floor^2 / (2 |v|): 6 mm/s at 20 m/s.
    """
    if smooth:
        return torch.sqrt(v**2 + floor**2)
    return v.abs().clamp_min(floor)


def _front_gate(
    dx: torch.Tensor, dy: torch.Tensor, psi: torch.Tensor, config: FeatureConfig
) -> torch.Tensor:
    """h1 of the angle from the heading psi to (dx, dy); all (..., M') broadcast."""
    cos_psi, sin_psi = torch.cos(psi), torch.sin(psi)
    # atan2(heading x offset, heading . offset) is the angle already wrapped to (-pi, pi].
    angle = torch.atan2(cos_psi * dy - sin_psi * dx, cos_psi * dx + sin_psi * dy)
    size = _abs(angle, config.eps_angle, config.smooth)
    decay = torch.exp(-config.c * size)
    if config.smooth:
        return decay * torch.sigmoid((math.pi / 2 - size) / config.gate_width)
    return torch.where(size <= math.pi / 2, decay, 0.0)


@dataclass(frozen=True)
class FeatureNormaliser:
    """Min-max normalisation (phi - low) / (high - low) of each of the 7 features.

    low, high: (7,) float64, fitted over all steps of the training demonstrations and stored
    with theta so that planning uses the same ones. A feature with high == low (e.g. phi_f when
    no scenario has a target-lane follower) gets range 1.
    """

    low: torch.Tensor
    high: torch.Tensor

    def __post_init__(self) -> None:
        n = len(FEATURE_NAMES)
        assert self.low.shape == (n,) and self.high.shape == (n,), (self.low.shape, self.high.shape)

    @classmethod
    def fit(cls, raw: torch.Tensor) -> FeatureNormaliser:
        """Fit on raw features (N, K, 7) of the training demonstrations."""
        assert raw.dim() == 3 and raw.shape[-1] == len(FEATURE_NAMES), tuple(raw.shape)
        bad = torch.nonzero(~torch.isfinite(raw))
        if bad.numel():
            i, k, j = (int(t) for t in bad[0])
            raise DataError(
                f"non-finite feature value at step {k} (overflow in exp? check the scene and "
                "c_p, c_f, speed_floor)",
                row=i + 1,
                column=FEATURE_NAMES[j],
            )
        flat = raw.detach().reshape(-1, raw.shape[-1]).to(torch.float64).cpu()
        normaliser = cls(low=flat.min(0).values, high=flat.max(0).values)
        for j in torch.nonzero(normaliser.high == normaliser.low).flatten().tolist():
            log.warning(
                "feature %s is constant (%g) on the fitting data: range set to 1",
                FEATURE_NAMES[j],
                normaliser.low[j].item(),
            )
        return normaliser

    @property
    def scale(self) -> torch.Tensor:
        """(7,) 1 / (high - low), with 1 where the range is degenerate."""
        span = self.high - self.low
        return 1.0 / torch.where(span > 0, span, torch.ones_like(span))

    def apply(self, raw: torch.Tensor) -> torch.Tensor:
        """Normalised features, raw (..., 7) -> (..., 7), on raw's device and dtype."""
        low, scale = self.low.to(raw), self.scale.to(raw)
        return (raw - low) * scale

    def to_dict(self) -> dict[str, list[float]]:
        return {"low": self.low.tolist(), "high": self.high.tolist()}

    @classmethod
    def from_dict(cls, values: dict[str, list[float]]) -> FeatureNormaliser:
        try:
            low, high = values["low"], values["high"]
        except KeyError as err:
            raise ConfigError(f"normaliser needs 'low' and 'high', missing {err}") from None
        return cls(
            low=torch.tensor(low, dtype=torch.float64), high=torch.tensor(high, dtype=torch.float64)
        )
