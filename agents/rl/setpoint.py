"""Velocity set-points: the policy's normalized action ``a`` in [-1, 1]^2 read as a surge-speed
and yaw-rate set-point, turned into the normalized tau proposal by a fixed inner loop recomputed
at every env step (``agents.rl.vec_env.combine``; the shield then filters that proposal as any
other).

Set-point (:meth:`SetpointConfig.reference`), piecewise linear so that ``a = 0`` is "stop"::

    u_ref = a_0 u_max  (a_0 >= 0),   a_0 u_reverse  (a_0 < 0);      r_ref = a_1 r_max

Inner loop (:class:`SetpointLoop`), on the estimated body velocities of the observation: a
P law on the speed errors plus the model's own drift (drag and Coriolis, ``marine_env.vessel
.drift``) cancelled at the estimated speeds, so that, unsaturated, ``u_dot = k_u (u_ref - u)``
and ``r_dot = k_r (r_ref - r)`` (case-study model: ``m11 u_dot = m22 v r + X_u u + X_uu |u| u +
tau_u``, ``m33 r_dot = (m11 - m22) u v + N_r r + N_rr |r| r + tau_r``)::

    tau = M (k (ref - vel) - f_(u, r)(x_hat)),   proposal = clip(tau / tau_max, -1, 1)

Default ranges, from the default vessel's limits (``VesselParams.terminal_speeds``: 1.42 m/s
surge under the full 20 N): ``u_max = 1.0`` m/s (drag 10.6 N there: about half the thrust is
left to accelerate and brake), ``u_reverse = 0.5`` m/s, ``r_max = 1.0`` rad/s (the full 3 N m
spins it up at 1.95 rad/s^2, from rest to ``r_max`` in about 0.5 s); gains ``k_u = k_r = 4 /s``
(a 0.25 s time constant, one decision interval; ``k dt = 0.2`` at ``dt = 0.05`` s).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from marine_env.validation import check_positive
from marine_env.vessel import STATE_DIM, R, U, V, VesselParams, drift

#: the policy's action parameterizations (``TrainConfig.action``)
ACTIONS = ("torque", "velocity")
_OBS_U, _OBS_V, _OBS_R = 4, 5, 6  # body velocities in the observation (marine_env.observations)


def check_action(action) -> str:
    """``action`` if it is one of :data:`ACTIONS`, else a ValueError naming it."""
    if action not in ACTIONS:
        raise ValueError(f"action={action!r}: expected one of {list(ACTIONS)}")
    return action


@dataclass(frozen=True)
class SetpointConfig:
    """Set-point ranges (m/s, rad/s) and inner-loop gains (1/s), module docstring."""

    u_max: float = 1.0
    u_reverse: float = 0.5
    r_max: float = 1.0
    k_u: float = 4.0
    k_r: float = 4.0

    def __post_init__(self) -> None:
        for name in ("u_max", "u_reverse", "r_max", "k_u", "k_r"):
            object.__setattr__(self, name, check_positive(f"SetpointConfig.{name}",
                                                          getattr(self, name)))

    def reference(self, actions: np.ndarray) -> np.ndarray:
        """The set-points ``(u_ref, r_ref)`` (N, 2) of normalized actions (N, 2), clipped to
        [-1, 1] first."""
        a = np.clip(np.asarray(actions, dtype=np.float64), -1.0, 1.0)
        surge = np.where(a[:, 0] >= 0.0, self.u_max, self.u_reverse) * a[:, 0]
        return np.stack([surge, self.r_max * a[:, 1]], axis=1)


class SetpointLoop:
    """The fixed inner loop of the module docstring for one vessel model: ``loop(actions, obs)
    -> proposal`` (N, 2) in the normalized tau box, from the stacked observations (N, obs)."""

    def __init__(self, config: SetpointConfig, vessel: VesselParams) -> None:
        if not isinstance(config, SetpointConfig):
            raise ValueError(f"setpoint={config!r}: expected a SetpointConfig")
        top_u, _ = vessel.terminal_speeds()
        for name in ("u_max", "u_reverse"):
            if getattr(config, name) >= top_u:
                raise ValueError(f"setpoint.{name}={getattr(config, name)!r}: expected below "
                                 f"the vessel's terminal surge speed {top_u:.3f} m/s (the "
                                 "set-point could not be held)")
        self.config, self.vessel = config, vessel
        self._mass = np.array([vessel.m11, vessel.m33])
        self._gain = np.array([config.k_u, config.k_r])
        self._scale = vessel.tau_max

    def __call__(self, actions: np.ndarray, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        states = np.zeros((obs.shape[0], STATE_DIM))
        states[:, U], states[:, V], states[:, R] = obs[:, _OBS_U], obs[:, _OBS_V], obs[:, _OBS_R]
        f = drift(states, self.vessel)[:, [U, R]]
        error = self.config.reference(actions) - states[:, [U, R]]
        tau = self._mass * (self._gain * error - f)
        return np.clip(tau / self._scale, -1.0, 1.0)
