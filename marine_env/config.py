"""Validated, frozen configuration of the environment."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from marine_env.disturbances import CURRENTS, EPS_WEIGHTS, NOISES
from marine_env.scenarios import SCENARIOS
from marine_env.validation import is_real
from marine_env.vessel import VESSELS, VesselParams

RENDER_MODES = ("human", "rgb_array")


def _check_number(name: str, value, low: float, high: float = np.inf, *, low_open=False,
                  integer=False) -> None:
    kind = "an integer" if integer else "a number"
    if integer and not isinstance(value, (int, np.integer)) or isinstance(value, bool):
        raise ValueError(f"{name}={value!r}: expected {kind} in "
                         f"{'(' if low_open else '['}{low}, {high}]")
    if not is_real(value) or value < low or (low_open and value == low) or value > high:
        raise ValueError(f"{name}={value!r}: expected {kind} in "
                         f"{'(' if low_open else '['}{low}, {high}]")


def _check_choice(name: str, value, choices) -> None:
    if value not in choices:
        raise ValueError(f"{name}={value!r}: expected one of {list(choices)}")


@dataclass(frozen=True)
class RewardConfig:
    """Reward weights: ``r = progress * (d_prev - d) + arrival (once) - violation * [unsafe]
    - effort * |a|^2`` with ``d`` the distance to the goal (m) and ``a`` the normalized action."""

    progress: float = 1.0
    arrival: float = 10.0
    violation: float = 10.0
    effort: float = 0.01

    def __post_init__(self) -> None:
        for name in ("progress", "arrival", "violation", "effort"):
            _check_number(f"reward.{name}", getattr(self, name), 0.0)


@dataclass(frozen=True)
class EnvConfig:
    """Arguments of :func:`marine_env.parallel_env`; see the env's docstring for their meaning."""

    n_agents: int = 4
    scenario: str = "paper"
    current: str = "none"
    gamma: float = 0.0
    noise: str = "none"
    eps: float = 0.0
    dt: float = 0.05
    substeps: int = 2
    t_bar: float | None = None
    max_time: float | None = None
    vessel: str | VesselParams = "default"
    render_mode: str | None = None
    n_neighbors: int = 3
    h_bar_gain: float | None = None
    reward: RewardConfig = field(default_factory=RewardConfig)
    eps_weights: tuple = EPS_WEIGHTS  # per-component scale of noise="weighted"

    def __post_init__(self) -> None:
        _check_number("n_agents", self.n_agents, 1, 1024, integer=True)
        _check_choice("scenario", self.scenario, SCENARIOS)
        _check_choice("current", self.current, CURRENTS)
        _check_choice("noise", self.noise, NOISES)
        _check_number("gamma", self.gamma, 0.0, 10.0)
        _check_number("eps", self.eps, 0.0, 10.0)
        _check_number("dt", self.dt, 0.0, 1.0, low_open=True)
        _check_number("substeps", self.substeps, 1, 1000, integer=True)
        if self.t_bar is not None:
            _check_number("t_bar", self.t_bar, 0.0, 1e5, low_open=True)
        if self.max_time is not None:
            _check_number("max_time", self.max_time, 0.0, 1e6, low_open=True)
        if self.h_bar_gain is not None:
            _check_number("h_bar_gain", self.h_bar_gain, 0.0, 1e3, low_open=True)
        _check_number("n_neighbors", self.n_neighbors, 0, 64, integer=True)
        if not isinstance(self.vessel, VesselParams):
            _check_choice("vessel", self.vessel, VESSELS)
        if self.render_mode is not None:
            _check_choice("render_mode", self.render_mode, RENDER_MODES)
        if not isinstance(self.reward, RewardConfig):
            raise ValueError(f"reward={self.reward!r}: expected a RewardConfig")
        weights = tuple(self.eps_weights) if isinstance(self.eps_weights, (tuple, list,
                                                                           np.ndarray)) else ()
        if len(weights) != 6 or not all(is_real(w) and w >= 0 for w in weights) \
                or max(weights) <= 0:
            raise ValueError(f"eps_weights={self.eps_weights!r}: expected 6 finite numbers >= 0 "
                             "(x, y, psi, u, v, r), not all zero")
        object.__setattr__(self, "eps_weights", tuple(float(w) for w in weights))

    @property
    def vessel_params(self) -> VesselParams:
        return self.vessel if isinstance(self.vessel, VesselParams) else VESSELS[self.vessel]
