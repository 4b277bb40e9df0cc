"""The held step of the true dynamics, for the red-team search: every sub-step's state by
``marine_env.physics.integrate_step`` (no second integrator), the path under constant
currents, and a case replayed with each vessel integrated under its own current."""

from __future__ import annotations

import numpy as np

from marine_env.physics import integrate_step
from marine_env.safety import barrier_values

_NO_PAIRS = np.empty((0, 2), dtype=np.int64)


def trajectory(states: np.ndarray, tau: np.ndarray, vessel: np.ndarray, dt: float,
               substeps: int) -> np.ndarray:
    """(substeps + 1, M, 6): the states at the start and at every RK4 sub-step end of a held
    step without current (``integrate_step`` on one sub-step at a time: the same arithmetic as
    one call on ``substeps``)."""
    h = dt / substeps
    out = np.empty((substeps + 1,) + states.shape)
    out[0] = states
    geo = np.zeros(4 + 2 * states.shape[0])
    worst = np.full(3 * states.shape[0], -np.inf)
    for j in range(substeps):
        out[j + 1] = integrate_step(out[j], tau, vessel, 0, 0.0, 0.0, np.zeros(2), geo,
                                    _NO_PAIRS, j * h, h, 1, worst)
    return out




def replay(x_true: np.ndarray, tau: np.ndarray, current: np.ndarray, vessel: np.ndarray,
           dt: float, substeps: int, specs, layout) -> list[np.ndarray]:
    """The largest value of every barrier of ``layout`` over a held step from the true joint
    state ``x_true`` (N, 6) under ``tau`` (N, 2) with each vessel in its own constant current
    ``current`` (N, 2), once per spec of ``specs`` (``marine_env.safety.SafetySpec``; e.g. the
    certificate's and the env's): each vessel integrated alone by ``integrate_step`` (the
    ``constant`` current model), the barriers at the start and at every sub-step end."""
    n, h = x_true.shape[0], dt / substeps
    states = np.array(x_true, dtype=np.float64)
    worst = [barrier_values(states, spec, layout) for spec in specs]
    geo, scratch = np.zeros(6), np.full(3, -np.inf)
    for j in range(substeps):
        for i in range(n):
            speed = float(np.hypot(*current[i]))
            direction = float(np.arctan2(current[i, 1], current[i, 0]))
            states[i:i + 1] = integrate_step(states[i:i + 1], tau[i:i + 1], vessel, 1, speed,
                                             direction, np.zeros(2), geo, _NO_PAIRS, j * h, h,
                                             1, scratch)
        worst = [np.maximum(w, barrier_values(states, spec, layout))
                 for w, spec in zip(worst, specs)]
    return worst


def interleave(x_a: np.ndarray, x_b: np.ndarray, tau_a: np.ndarray,
               tau_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The states (2T, 6) and held inputs (2T, 2) of slot pairs, ``a`` in the even rows."""
    states = np.empty((2 * len(x_a), 6))
    states[0::2], states[1::2] = x_a, x_b
    tau = np.empty((2 * len(x_a), 2))
    tau[0::2], tau[1::2] = tau_a, tau_b
    return states, tau


def shifted_path(x_a: np.ndarray, x_b: np.ndarray, tau_a: np.ndarray, tau_b: np.ndarray,
                 current: np.ndarray, vessel: np.ndarray, dt: float,
                 substeps: int) -> np.ndarray:
    """(substeps + 1, 2T, 6): the held steps of the slot pairs ``(x_a[t], x_b[t])`` (rows
    ``2t``, ``2t + 1``) under their constant currents ``current[t] = (w_a, w_b)``: the path
    without current shifted by ``w t`` (``worst_case``'s identity)."""
    path = trajectory(*interleave(x_a, x_b, tau_a, tau_b), vessel, dt, substeps)
    times = np.arange(substeps + 1)[:, None, None] * (dt / substeps)
    path[:, 0::2, :2] += current[None, :, :2] * times
    path[:, 1::2, :2] += current[None, :, 2:] * times
    return path
