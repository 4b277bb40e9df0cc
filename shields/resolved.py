"""The shield's options resolved for one env: :func:`resolve` ``(config, *, eps, dt, t_bar,
h_bar_gain, uniform_current) -> ResolvedShield``.

Every automatic (``None``) option of :class:`shields.config.ShieldConfig` gets its value here,
once, from the declared ``eps``, the mode and the env's model; the filter core reads the
resolved object only, and the step info and summaries carry :meth:`ResolvedShield.as_dict`.
The robust quantities among them move continuously with ``eps``: each keeps its small-eps
value up to ``EPS_BLEND[0]`` and reaches its large-eps one at ``EPS_BLEND[1]``, linearly between
(:func:`small_eps_share`). Only the goal row's form (sampled or the paper's), a choice between
two rows rather than a quantity, still switches at an ``eps``; ``ResolvedShield.thresholds``
lists it.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from marine_env.disturbances import UNIFORM_CURRENTS
from shields.config import FLAT_NAMES, GROUPS, ShieldConfig

#: The declared eps over which the automatic robust defaults go from their small-eps values
#: (at and below the first) to their large-eps ones (at and above the second), linearly.
EPS_BLEND = (0.25, 0.5)
#: ``barrier.pair_lead=None``: the bow points' lead (m) at small eps, times
#: :func:`small_eps_share` (the paper's ``h_ij``, lead 0, from ``EPS_BLEND[1]`` on).
PAIR_LEAD = 0.5
#: (``view.munk=None``: the share of the Munk term in the braking view row is
#: :func:`small_eps_share`; ``True``: all of it, ``False``: none.)
#: ``goal.row=None``: the sampled CLF row in centralized mode where the declared ``eps`` is at
#: most this; the paper's row above and in decentralized mode.
CLF_SAMPLED_MAX_EPS = 0.25
#: ``barrier.reverse_speed=None``: the reverse-speed limit (m/s) at small eps and a current of at
#: most half of it; ``max(REVERSE_SPEED, 2 gamma)`` (a vessel can back at twice the current's
#: bound, so make way astern over ground against any current), divided by
#: :func:`small_eps_share` (it widens to no limit, 0, at ``EPS_BLEND[1]``).
REVERSE_SPEED = 1.0
#: The thresholds in force, by the resolved option they decide.
THRESHOLDS = (("clf_row", CLF_SAMPLED_MAX_EPS),)


def small_eps_share(eps: float) -> float:
    """1 for ``eps <= EPS_BLEND[0]``, 0 for ``eps >= EPS_BLEND[1]``, linear between: how much
    of its small-eps value an automatic robust default keeps at the declared ``eps``."""
    low, high = EPS_BLEND
    return float(np.clip((high - eps) / (high - low), 0.0, 1.0))


@dataclass(frozen=True)
class ResolvedShield:
    """Every shield option for one env, flat, with the automatic ones decided.

    The names are the flat ones the filter core reads (``action_weight``, ``elastic_priority``,
    ``clf_row`` ...; ``shields.config.FLAT_NAMES`` maps each to its ``group.field``). Resolved:
    ``h_bar_gain`` (the config's or the scenario's), ``clf_row`` (``"paper"``/``"sampled"``),
    ``clf_horizon`` (s; the config's or ``dt``), ``clf_cuts`` (tangent cuts per input channel of
    the sampled row, 0 for the paper's), ``fxt_exponents`` ``(gamma_1, gamma_2) = (1 + 1/mu,
    1 - 1/mu)`` and ``fxt_gain`` ``alpha_1 = alpha_2 = mu pi / (2 T_bar)`` (Th: FxTS new),
    ``view_munk`` (the Munk term's share in [0, 1]), ``pair_lead`` (m), ``uniform_current``
    (the config's or the env's current model), ``reverse_speed`` (m/s, 0: off),
    ``gain_max = gain_max_dt / dt``, ``margin`` (``margin=None``: ``"local"``) and
    ``margin_share`` (how much of the ``local`` bounds the QP enforces, ``shields.rows.margins``:
    1 where ``margin="local"`` is given, :func:`small_eps_share` where automatic).
    ``automatic``: the options that were ``None`` and were decided here; ``thresholds``: the
    ``(option, largest eps)`` rules those used; ``eps``, ``dt``, ``t_bar``: what it was
    resolved for.
    """

    eps: float
    dt: float
    t_bar: float
    # top level
    mode: str
    clf: bool
    margin: str
    margin_share: float
    sampled_data: bool
    slack_gain: bool
    cbf_gain: float
    h_bar_gain: float
    solver: str
    residual_tol: float
    fallback: str
    timings_in_info: bool
    # qp
    action_weight: float
    clf_slack_weight: float
    clf_slack_linear: float
    cbf_slack_weight: float
    gain_max_dt: float
    gain_max: float
    recovery_gain: float
    # goal
    mu: float
    fxt_exponents: tuple[float, float]
    fxt_gain: float
    clf_row: str
    clf_horizon: float
    clf_grid: int
    clf_cuts: int
    # view
    view_barrier: str
    view_decel: float
    view_munk: float
    # barrier
    sigma: float
    pair_lead: float
    uniform_current: bool
    reverse_speed: float
    reverse_gain: float
    # elastic
    elastic_weight: float
    elastic_linear: float
    elastic_priority: tuple[float, float, float, float]
    elastic_clf_priority: float
    # calibration
    calibration_samples: int
    lipschitz_safety: float
    seed: int
    # cluster
    cluster_resolve: bool
    cluster_hops: int
    cluster_solver: str
    # provenance
    automatic: tuple[str, ...] = ()
    thresholds: tuple[tuple[str, float], ...] = THRESHOLDS

    def as_dict(self) -> dict:
        """Every field, JSON-ready (tuples as lists, ``thresholds`` as a dict)."""
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "thresholds":
                value = {name: eps for name, eps in value}
            elif isinstance(value, tuple):
                value = list(value)
            out[f.name] = value
        return out

    @classmethod
    def from_dict(cls, data: dict) -> ResolvedShield:
        """The inverse of :meth:`as_dict`."""
        data = dict(data)
        data["thresholds"] = tuple((k, float(v)) for k, v in data["thresholds"].items())
        for name in ("fxt_exponents", "elastic_priority", "automatic"):
            data[name] = tuple(data[name])
        return cls(**data)


def resolve(config: ShieldConfig, *, eps: float, dt: float, t_bar: float, h_bar_gain: float,
            uniform_current: bool, current: str = "", gamma: float = 0.0) -> ResolvedShield:
    """``config`` resolved for an env with the declared current bound ``gamma`` and estimation
    bound ``eps``, step ``dt``,
    convergence time ``t_bar`` (the scenario's ``T_bar``), the scenario's ``h_bar_gain`` and
    ``uniform_current`` (whether the env's current model is one field at every vessel,
    ``marine_env.disturbances.UNIFORM_CURRENTS``; ``current``: the model's name, for messages)."""
    if not isinstance(config, ShieldConfig):
        raise TypeError(f"resolve(config={config!r}): expected a ShieldConfig")
    goal, view, barrier = config.goal, config.view, config.barrier
    automatic = []

    def auto(name: str, given, rule):
        if given is not None:
            return given
        automatic.append(name)
        return rule

    share = small_eps_share(eps)
    clf_row = auto("clf_row", goal.row, "sampled" if config.mode == "centralized"
                   and eps <= CLF_SAMPLED_MAX_EPS else "paper")
    flat = {flat: getattr(getattr(config, group), name)
            for flat, (group, name) in FLAT_NAMES.items()}
    flat.update(
        h_bar_gain=float(auto("h_bar_gain", config.h_bar_gain, h_bar_gain)),
        gain_max=config.qp.gain_max_dt / dt,
        fxt_exponents=(1.0 + 1.0 / goal.mu, 1.0 - 1.0 / goal.mu),
        fxt_gain=goal.mu * np.pi / (2.0 * t_bar),
        clf_row=clf_row,
        clf_horizon=float(auto("clf_horizon", goal.horizon, dt)),
        clf_cuts=goal.grid + 1 if clf_row == "sampled" else 0,
        view_munk=float(auto("view_munk", view.munk, share)),
        pair_lead=float(auto("pair_lead", barrier.pair_lead, PAIR_LEAD * share)),
        uniform_current=bool(auto("uniform_current", _uniform(barrier.uniform_current,
                                                              uniform_current, current),
                                  uniform_current)),
        reverse_speed=float(auto("reverse_speed", barrier.reverse_speed,
                                 max(REVERSE_SPEED, 2.0 * gamma) / share if share > 0.0
                                 else 0.0)))
    top = {f.name: getattr(config, f.name) for f in fields(config) if f.name not in GROUPS}
    top.pop("h_bar_gain")
    top["margin"] = auto("margin", config.margin, "local")
    top["margin_share"] = share if config.margin is None else float(top["margin"] == "local")
    return ResolvedShield(eps=float(eps), dt=float(dt), t_bar=float(t_bar), **top, **flat,
                          automatic=tuple(automatic))


def _uniform(given: bool | None, env_uniform: bool, current: str) -> bool | None:
    """``barrier.uniform_current`` as given, refused where it claims a uniform current the env's
    current model does not have (the pair rows would then drop the relative current's worst
    case, ``shields.rows.rd2``, and the certificate would rest on a false premise)."""
    if given and not env_uniform:
        raise ValueError(
            "ShieldConfig.barrier.uniform_current=True assumes one current field at every vessel, "
            f"but the env's current model {current or '(unnamed)'!r} is not uniform (uniform: "
            f"{', '.join(UNIFORM_CURRENTS)}); leave it None (automatic) or use a uniform model")
    return given


def resolve_for(config: ShieldConfig, model) -> ResolvedShield:
    """``config`` resolved for a filter's model (``shields.filter.FilterModel``, e.g.
    ``FilterModel.from_env(env)``): its declared ``gamma``, ``eps``, ``dt``, scenario and current
    model."""
    return resolve(config, eps=model.eps, dt=model.dt, t_bar=model.scenario.t_bar,
                   h_bar_gain=model.scenario.h_bar_gain, uniform_current=model.uniform_current,
                   current=model.current, gamma=model.gamma)


__all__ = ["CLF_SAMPLED_MAX_EPS", "EPS_BLEND", "PAIR_LEAD", "REVERSE_SPEED", "THRESHOLDS",
           "ResolvedShield", "resolve", "small_eps_share",
           "resolve_for"]
