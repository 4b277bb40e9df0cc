"""The shield in front of a batched env (``marine_env.vector_env``): every scenario's proposal
goes through the robust CBF-FxT-CLF QP of the single :class:`shields.Shield`, the applied
actions of all B scenarios step the batched env in one call, and the shield's figures come back
as arrays.

Scenario ``b`` is, bit for bit, ``Shield(marine_env.parallel_env(**env_kwargs), config)`` reset
with scenario ``b``'s seed: each scenario has its own :class:`shields.filter.SafetyFilter` (the
same rows, margins, certificate, fallback and safety status; its solver's warm state), set up
again for each new episode as the single shield's ``reset`` does. The filters run one after the
other: the B QPs are independent, so they are solved one scenario at a time.
"""

from __future__ import annotations

import numpy as np

from marine_env.vector import MarineVectorEnv, VectorStep, batch_actions
from shields.config import ShieldConfig
from shields.filter import FilterModel, SafetyFilter
from shields.report import FLAT_KEYS, SAFETY_COLUMN, SAFETY_STATUSES, StepReport

#: The arrays of ``infos["shield"]`` (each (B, N)), beside ``proposed`` and ``applied``
#: (B, N, 2): the flat keys of the single shield's ``info[agent]`` and ``safety``.
ARRAY_KEYS = FLAT_KEYS + ("safety",)


class VectorShield:
    """``VectorShield(venv, config=None, **options)``: the shield over a
    :class:`marine_env.vector.MarineVectorEnv` (module docstring), with the options of
    :class:`shields.Shield`.

    ``step(actions (B, N, 2))`` filters the proposed actions and steps the batched env with the
    applied ones; its ``infos`` are the batched env's plus ``infos["shield"]``: ``proposed``
    and ``applied`` (B, N, 2), per agent (B, N) the single shield's flat keys
    (``shield_intervention``, ``shield_fallback``, ``shield_certified``, ...; as floats) and
    ``safety``, each agent's status as its index in :data:`SAFETY_STATUSES`, and per scenario
    (B,) ``status`` and ``fallback_stage``. ``reports`` holds each scenario's last
    :class:`shields.report.StepReport`. A pickled or copied VectorShield continues bit for bit.
    """

    statuses = SAFETY_STATUSES

    def __init__(self, venv: MarineVectorEnv, config: ShieldConfig | None = None,
                 **options) -> None:
        if not isinstance(venv, MarineVectorEnv):
            raise TypeError(f"VectorShield(venv={venv!r}): expected a MarineVectorEnv "
                            "(marine_env.vector_env); a single env takes shields.Shield")
        self.venv = venv
        self.config = ShieldConfig.given(config, options, "VectorShield")
        self.num_envs = venv.num_envs
        self.cores = [SafetyFilter(FilterModel.from_env(venv.scenario_env(b)), self.config)
                      for b in range(self.num_envs)]
        self.reports: list[StepReport | None] = [None] * self.num_envs
        self._previous: list[np.ndarray | None] = [None] * self.num_envs
        self._started = False

    @property
    def action_space(self):
        return self.venv.action_space

    @property
    def observation_space(self):
        return self.venv.observation_space

    def reset(self, *, seed=None, options: dict | None = None):
        """Reset every scenario (``MarineVectorEnv.reset``) and set each filter up for its new
        scenario; ``(obs, infos)``."""
        result = self.venv.reset(seed=seed, options=options)
        for b in range(self.num_envs):
            self._new_episode(b)
        self._started = True
        return result

    def step(self, actions) -> VectorStep:
        """Filter ``actions`` (B, N, 2) in ``[-1, 1]`` (finite values outside are clipped, as
        the single shield clips them) and step every scenario with the applied actions."""
        if not self._started:
            raise RuntimeError("step() called before reset(); call reset() first")
        proposal, _ = batch_actions(actions, self.venv.action_space.shape)
        x_hat = self.venv.x_hat
        applied = np.empty_like(proposal)
        for b, core in enumerate(self.cores):
            applied[b], self.reports[b] = core.filter(x_hat[b], proposal[b], self._previous[b])
            self._previous[b] = applied[b]
        table = np.stack([report.agent_table(core.layout)  # (B, N, columns)
                          for report, core in zip(self.reports, self.cores)])
        step = self.venv.step(applied)
        shield = {key: table[..., k] for k, key in enumerate(FLAT_KEYS)}
        shield["safety"] = table[..., SAFETY_COLUMN].astype(np.int8)
        shield.update(proposed=proposal, applied=applied,
                      status=np.array([r.status for r in self.reports]),
                      fallback_stage=np.array([r.fallback for r in self.reports]))
        step.infos["shield"] = shield
        for b in np.flatnonzero(step.infos["_final"]):  # reset within the step: new episodes
            self._new_episode(int(b))
        return step

    def _new_episode(self, b: int) -> None:
        """Scenario ``b`` started an episode: its filter set up for the scenario, as
        ``Shield.reset`` does (which also forgets the solver's warm state)."""
        self.cores[b].set_model(FilterModel.from_env(self.venv.scenario_env(b)))
        self._previous[b] = None
        self.reports[b] = None

    def close(self) -> None:
        self.venv.close()
