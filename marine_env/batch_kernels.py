"""Compiled step of B scenarios of one config (numba): the single env's kernels called in a loop
over the scenarios, so that :class:`marine_env.vector.MarineVectorEnv` advances all of them in one
call and each scenario's numbers are those of ``MarineVehiclesEnv.step`` bit for bit.

Per scenario ``b`` and in the single env's order: RK4 with the current and the true barriers at
every sub-step (``physics.integrate_step``), the step's safety summary
(``safety.step_summary``), the goal CLF ``V`` (``safety._clf_kernel``), first arrivals in the goal
set, the distance to the goal, the reward terms (``rewards._terms``), and, with the estimation
error ``noise`` given, ``x_hat = x + noise`` and the observations
(``observations._observations``). All arrays are B-leading; ``BatchRows`` in
``marine_env.batch_state`` names them.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from marine_env.observations import _observations
from marine_env.physics import integrate_step
from marine_env.rewards import _terms
from marine_env.safety import _clf_kernel, step_summary


@njit(cache=True)
def _finite(values):
    for v in values.flat:
        if not np.isfinite(v):
            return False
    return True


@njit(cache=True)
def clip_actions(joint, clipped, n_clipped):
    """``clipped = min(max(joint, -1), 1)`` and the per-agent count of changed components, as
    ``validation.joint_action`` clips; returns the flat index ``b N + i`` of the first agent
    with a NaN or inf component, or -1 (then all is written)."""
    b_count, n, dim = joint.shape
    for b in range(b_count):
        for i in range(n):
            count = 0
            for k in range(dim):
                value = joint[b, i, k]
                if not np.isfinite(value):
                    return b * n + i
                low = max(value, -1.0)
                clipped[b, i, k] = min(low, 1.0)
                count += clipped[b, i, k] != value
            n_clipped[b, i] = count
    return -1


@njit(cache=True)
def integrate_batch(states, joint, scale, vp, model, gamma, direction, phase, geo, pairs,
                    step_count, dt, substeps, out, worst):
    """Every scenario's end state into ``out`` and its worst true barriers into ``worst``
    (reset to ``-inf`` first); ``states`` is not touched. Returns the first scenario whose
    state or barriers left the finite numbers, or -1."""
    for b in range(states.shape[0]):
        worst[b, :] = -np.inf
        out[b] = integrate_step(states[b], joint[b] * scale, vp, model, gamma, direction[b],
                                phase[b], geo[b], pairs, step_count[b] * dt, dt, substeps,
                                worst[b])
        if not (_finite(out[b]) and _finite(worst[b])):
            return b
    return -1


@njit(cache=True)
def commit_batch(states, joint, out, worst, pairs, geo, goals, clf, weights, step_count, dt,
                 goal_time, dist, pair_max, view_max, nearest, rows, value, terms):
    """After :func:`integrate_batch`: per scenario the step's summary (``pair_max``,
    ``view_max``, ``nearest``, ``rows``), ``V`` at the end state (``value``), first arrivals
    (``goal_time``), the reward ``terms``; then ``states``, ``dist`` and ``step_count`` move on.
    ``clf[b]``: goal level, c1, c2, rho_0^2 of scenario ``b``."""
    n = states.shape[1]
    arrived = np.empty(n, dtype=np.bool_)
    unsafe = np.empty(n, dtype=np.bool_)
    new_dist = np.empty(n)
    for b in range(states.shape[0]):
        pair_max[b], view_max[b], nearest[b], rows[b] = step_summary(worst[b], pairs, n,
                                                                     geo[b, 0])
        value[b] = _clf_kernel(out[b], goals[b], clf[b, 1], clf[b, 2], clf[b, 3])[0]
        t = (step_count[b] + 1) * dt
        for i in range(n):
            arrived[i] = value[b, i] <= clf[b, 0] and np.isnan(goal_time[b, i])
            if arrived[i]:
                goal_time[b, i] = t
            dx, dy = out[b, i, 0] - goals[b, i, 0], out[b, i, 1] - goals[b, i, 1]
            new_dist[i] = np.sqrt(dx * dx + dy * dy)
            unsafe[i] = max(pair_max[b, i], view_max[b, i]) > 0.0
        terms[b] = _terms(weights, dist[b], new_dist, arrived, unsafe, joint[b])
        dist[b] = new_dist
        states[b] = out[b]
        step_count[b] += 1


@njit(cache=True)
def observe_batch(states, noise, goals, poi, n_neighbors, t_bar, step_count, dt, near, x_hat,
                  obs):
    """``x_hat = states + noise`` and the observations of every scenario at its time
    ``step_count * dt``; ``near`` (B, N, K) the K nearest neighbours (from
    ``observations.nearest_neighbours``) or (B, 0, 0) for the kernel's own search."""
    for b in range(states.shape[0]):
        x_hat[b] = states[b] + noise[b]
        time_left = (t_bar[b] - step_count[b] * dt) / t_bar[b]
        obs[b] = _observations(x_hat[b], goals[b], poi[b], n_neighbors, time_left, near[b])


@njit(cache=True)
def step_batch(states, joint, scale, vp, model, gamma, direction, phase, geo, pairs, step_count,
               dt, substeps, goals, clf, weights, goal_time, dist, out, worst, pair_max,
               view_max, nearest, rows, value, terms, observe, noise, poi, n_neighbors, t_bar,
               near, x_hat, obs):
    """One step of every scenario in one call: :func:`integrate_batch`, then (all finite)
    :func:`commit_batch` and, with ``observe``, :func:`observe_batch` (else the caller draws
    the estimation error and observes). Returns -1, or the first scenario that left the finite
    numbers (nothing is then changed)."""
    bad = integrate_batch(states, joint, scale, vp, model, gamma, direction, phase, geo, pairs,
                          step_count, dt, substeps, out, worst)
    if bad >= 0:
        return bad
    commit_batch(states, joint, out, worst, pairs, geo, goals, clf, weights, step_count, dt,
                 goal_time, dist, pair_max, view_max, nearest, rows, value, terms)
    if observe:
        observe_batch(states, noise, goals, poi, n_neighbors, t_bar, step_count, dt, near,
                      x_hat, obs)
    return -1
