"""``Shield``: the PettingZoo parallel wrapper around the filter core (``shields.filter``).

One step: validate the proposal (the env's own checks) -> ``SafetyFilter.filter(x_hat, proposal)``
-> the env steps with the applied action -> ``info[agent]["shield"]`` (``shields.report``); the
first step of an episode also carries ``info[agent]["shield_config"]``, the options in force
(``shields.resolved.ResolvedShield.as_dict``). The guarantee behind ``certified`` is stated in
``shields.certificate``.
"""

from __future__ import annotations

import time

import numpy as np
from numba import njit
from pettingzoo.utils import BaseParallelWrapper

from shields.config import ShieldConfig
from shields.filter import FilterModel, SafetyFilter
from shields.report import FLAT_KEYS, TIMING_KEYS, StepReport

#: dtypes :meth:`Shield.step_joint` takes at once (as the env's own fast check).
FAST_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))
#: What the wrapped env must expose (``marine_env.MarineVehiclesEnv``).
MODEL_ATTRIBUTES = ("scenario", "vessel", "gamma", "eps", "dt", "layout", "action_scale",
                    "x_hat", "validate_actions")


class Shield(BaseParallelWrapper):
    """Robust CBF-FxT-CLF QP shield. ``Shield(env, config=None, **options)``: a
    :class:`shields.config.ShieldConfig`, or keyword options, each one of its top-level names
    (``mode="decentralized"``, ``goal={"row": "paper"}``) or a group field's flat name
    (``clf_row="paper"`` for ``goal.row``; ``shields.config.FLAT_NAMES``), built with
    :meth:`ShieldConfig.from_options`. ``filter`` and ``rows`` are those of the core
    (:class:`shields.filter.SafetyFilter`), on ``env.unwrapped.x_hat`` by default.
    ``step_joint`` is ``step`` for a joint action array (``agents.rl.vec_env``)."""

    def __init__(self, env, config: ShieldConfig | None = None, **options) -> None:
        super().__init__(env)
        self.config = ShieldConfig.given(config, options, "Shield")
        base = env.unwrapped
        missing = [name for name in MODEL_ATTRIBUTES if not hasattr(type(base), name)
                   and not hasattr(base, name)]
        if missing:
            raise TypeError(f"Shield needs env.unwrapped.{missing[0]}; got {type(base).__name__}")
        self._base = base
        self.core = SafetyFilter(FilterModel.from_env(base), self.config)
        self._direct = env is base and hasattr(base, "step_array")  # one array, no dict
        self.last_report: StepReport | None = None
        self._previous_applied: np.ndarray | None = None
        self._last_agents: list[str] = []

    @property
    def structure(self):
        return self.core.structure

    @property
    def bounds(self):
        return self.core.bounds

    @property
    def domain(self):
        return self.core.domain

    def reset(self, seed=None, options=None):
        result = self.env.reset(seed=seed, options=options)
        self.core.set_model(FilterModel.from_env(self._base))  # the scenario may be new
        self.last_report = None
        self._previous_applied = None
        return result

    def rows(self, x_hat: np.ndarray):
        return self.core.rows(x_hat)

    def filter(self, proposal: np.ndarray, x_hat: np.ndarray | None = None
               ) -> tuple[np.ndarray, StepReport]:
        """Applied normalized joint action (N, 2) for a proposed one, and the step's report."""
        x_hat = self._base.x_hat if x_hat is None else x_hat
        applied, report = self.core.filter(x_hat, proposal)
        self.last_report = report
        return applied, report

    def step(self, actions: dict):
        proposal, _ = self._base.validate_actions(actions)  # clear errors, env untouched
        return self._step(proposal)

    def step_joint(self, joint: np.ndarray, flat_info: bool = False):
        """:meth:`step` for the joint action as one ``(N, 2)`` array in agent order (what a
        vectorized trainer holds, ``agents.rl.vec_env``), without a dict and its per-agent
        checks: a finite float array of that shape is clipped into the box at once; one with
        NaN or inf goes through :meth:`step` for its error naming the agent. ``flat_info``: only
        the flat ``shield_*`` keys in ``info`` (``shields.report.FLAT_KEYS``), for a caller that
        folds steps and completes the last one with :meth:`complete_infos`."""
        agents = self._base.agents
        if type(joint) is not np.ndarray or joint.shape != (len(agents), 2) or not agents:
            if agents:
                raise ValueError(f"step_joint: a joint action of "
                                 f"{getattr(joint, 'shape', type(joint).__name__)}; expected "
                                 f"a numpy array of shape ({len(agents)}, 2)")
            return self.step({})  # not running: the env's error
        finite, clipped = _clip_finite(joint) if joint.dtype in FAST_DTYPES else (False, None)
        if not finite:
            return self.step(dict(zip(agents, joint)))  # the env's checks and errors
        return self._step(clipped, flat_info)

    def complete_infos(self, infos: dict) -> None:
        """Turn the last step's ``infos`` (agent -> info) that :meth:`step_joint` gave with
        ``flat_info`` into those :meth:`step` gives (``info[agent]["shield"]`` and the flat keys,
        in its order)."""
        if self.last_report is None:
            raise RuntimeError("complete_infos() before a step")
        timings = self.config.timings_in_info
        keys = FLAT_KEYS + (TIMING_KEYS if timings else ())
        options = {}
        for agent in self._last_agents:
            info = infos[agent]
            for key in keys:
                info.pop(key, None)
            if "shield_config" in info:  # after the report's keys, as step() writes them
                options[agent] = info.pop("shield_config")
        self.last_report.write_infos(infos, self._last_agents, self.core.layout, timings)
        for agent, value in options.items():
            infos[agent]["shield_config"] = value

    def _step(self, proposal: np.ndarray, flat_info: bool = False):
        agents = list(self._base.agents)
        first = self._previous_applied is None  # the episode's first step
        # reversal (chatter, per agent-step) against the previous step's applied action
        applied, report = self.core.filter(self._base.x_hat, proposal, self._previous_applied)
        self.last_report = report
        self._previous_applied = applied
        self._last_agents = agents
        if self._direct:
            observations, rewards, terminations, truncations, infos = self._base.step_array(
                np.ascontiguousarray(applied, dtype=np.float64))
        else:
            observations, rewards, terminations, truncations, infos = self.env.step(
                {a: applied[i] for i, a in enumerate(agents)})
        start = time.perf_counter()
        report.write_infos(infos, agents, self.core.layout, self.config.timings_in_info,
                           flat_info)
        if first:  # the options in force, once per episode
            options = self.core.resolved.as_dict()
            for agent in agents:
                infos[agent]["shield_config"] = options
        report.timings["info"] = time.perf_counter() - start
        return observations, rewards, terminations, truncations, infos


@njit(cache=True)
def _clip_finite(joint):
    """``(finite, clip(joint as float64, -1, 1))`` in one compiled pass (``finite`` False at
    the first NaN or inf, the rest then unset): :meth:`Shield.step_joint`'s check and clip, as
    ``np.minimum(np.maximum(joint.astype(np.float64), -1.0), 1.0)`` gives them."""
    out = np.empty(joint.shape)
    for i in range(joint.shape[0]):
        for j in range(joint.shape[1]):
            value = np.float64(joint[i, j])
            if not np.isfinite(value):
                return False, out
            out[i, j] = min(max(value, -1.0), 1.0)
    return True, out
