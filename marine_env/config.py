"""Validated, frozen configuration of the environment."""

from __future__ import annotations

from dataclasses import MISSING, asdict, dataclass, field, fields, is_dataclass

import numpy as np

from marine_env.disturbances import CURRENTS, EPS_WEIGHTS, NOISES
from marine_env.scenarios import SCENARIOS
from marine_env.validation import check_choice, check_number, is_real
from marine_env.vessel import VESSELS, VesselParams

RENDER_MODES = ("human", "rgb_array")


def _number(obj, name: str, low: float, high: float = np.inf, *, low_open=False,
            integer=False, owner: str = "EnvConfig") -> None:
    """Check field ``name`` of the frozen ``obj`` is a number in ``[low, high]`` (numpy scalars
    accepted, bools rejected) and store it as a Python int/float."""
    kind = "an integer" if integer else "a number"
    bounds = f"{'(' if low_open else '['}{low}, {high}]"
    object.__setattr__(obj, name, check_number(f"{owner}.{name}", getattr(obj, name), low, high,
                                               low_open=low_open, integer=integer,
                                               expected=f"{kind} in {bounds}"))


def _choice(obj, name: str, choices) -> None:
    """Check field ``name`` of the frozen ``obj`` is one of the strings ``choices``."""
    object.__setattr__(obj, name, check_choice(f"EnvConfig.{name}", getattr(obj, name), choices))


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
            _number(self, name, 0.0, owner="EnvConfig.reward")


@dataclass(frozen=True)
class EnvConfig:
    """Arguments of :func:`marine_env.parallel_env`; see the env's docstring for their meaning.
    ``start_gap`` (m, the random scenario's): the least distance between starts, ``None`` for
    ``marine_env.scenarios.start_gap`` (the env's own barriers at rest); a larger gap keeps the
    starts inside a shield's robust sets (``shields.start_gap.robust_start_gap``), the square
    growing with it so that the density relative to the gap stays the default's.

    Numbers may be Python or numpy scalars (stored as Python ``int``/``float``); bools are not
    numbers here. The episode length is ``max_time`` (s) or ``max_cycles`` (env steps, the name
    PettingZoo's tests use), not both; neither means ``t_bar + 10 s``.
    """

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
    max_cycles: int | None = None
    vessel: str | VesselParams = "default"
    render_mode: str | None = None
    n_neighbors: int = 3
    h_bar_gain: float | None = None
    start_gap: float | None = None
    reward: RewardConfig = field(default_factory=RewardConfig)
    eps_weights: tuple = EPS_WEIGHTS  # per-component scale of noise="weighted"

    def __post_init__(self) -> None:
        _number(self, "n_agents", 1, 1024, integer=True)
        _choice(self, "scenario", SCENARIOS)
        _choice(self, "current", CURRENTS)
        _choice(self, "noise", NOISES)
        _number(self, "gamma", 0.0, 10.0)
        _number(self, "eps", 0.0, 10.0)
        _number(self, "dt", 0.0, 1.0, low_open=True)
        _number(self, "substeps", 1, 1000, integer=True)
        if self.t_bar is not None:
            _number(self, "t_bar", 0.0, 1e5, low_open=True)
        if self.max_time is not None:
            _number(self, "max_time", 0.0, 1e6, low_open=True)
        if self.max_cycles is not None:
            _number(self, "max_cycles", 1, 10**8, integer=True)
            if self.max_time is not None:
                raise ValueError(f"EnvConfig.max_time={self.max_time!r} and max_cycles="
                             f"{self.max_cycles!r}:"
                                 " give one episode length, not both")
        if self.h_bar_gain is not None:
            _number(self, "h_bar_gain", 0.0, 1e3, low_open=True)
        if self.start_gap is not None:
            _number(self, "start_gap", 0.0, 100.0, low_open=True)
            if self.scenario != "random":
                raise ValueError(f"EnvConfig.start_gap={self.start_gap!r} with scenario="
                                 f"{self.scenario!r}: only the random scenario takes a gap")
        _number(self, "n_neighbors", 0, 64, integer=True)
        if not isinstance(self.vessel, VesselParams):
            _choice(self, "vessel", VESSELS)
        if self.render_mode is not None:
            _choice(self, "render_mode", RENDER_MODES)
        if not isinstance(self.reward, RewardConfig):
            raise ValueError(f"EnvConfig.reward={self.reward!r}: expected a RewardConfig")
        weights = tuple(self.eps_weights) if isinstance(self.eps_weights, (tuple, list,
                                                                           np.ndarray)) else ()
        if len(weights) != 6 or not all(is_real(w) and w >= 0 for w in weights) \
                or max(weights) <= 0:
            raise ValueError(f"EnvConfig.eps_weights={self.eps_weights!r}: expected 6 finite "
                             "numbers >= 0 (x, y, psi, u, v, r), not all zero")
        object.__setattr__(self, "eps_weights", tuple(float(w) for w in weights))

    def to_options(self) -> dict:
        """The keyword arguments that build this config, JSON-ready: ``n_agents``,
        ``scenario`` and every field off its default (``reward`` and a ``VesselParams`` as dicts of
        their fields, ``eps_weights`` as a list); :meth:`from_options` is the inverse."""
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            default = f.default_factory() if f.default is MISSING else f.default
            if f.name in ("n_agents", "scenario") or value != default:
                if is_dataclass(value):
                    value = asdict(value)
                out[f.name] = list(value) if isinstance(value, tuple) else value
        return out

    @classmethod
    def from_options(cls, options: dict) -> EnvConfig:
        """The config of :meth:`to_options`'s dict (``reward`` and ``vessel`` may be dicts)."""
        options = dict(options)
        if isinstance(options.get("reward"), dict):
            options["reward"] = RewardConfig(**options["reward"])
        if isinstance(options.get("vessel"), dict):
            options["vessel"] = VesselParams(**options["vessel"])
        return cls(**options)

    @property
    def vessel_params(self) -> VesselParams:
        return self.vessel if isinstance(self.vessel, VesselParams) else VESSELS[self.vessel]
