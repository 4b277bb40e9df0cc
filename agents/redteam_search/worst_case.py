"""The worst case of one certified barrier over the eps-ball and the current, over a held step.

``shields.certificate`` states: with the step's robust row met with the certified margins, for
every current ``|w| <= gamma`` and every true state within ``eps`` of ``x_hat``, each barrier
``h`` stays ``<= 0`` at every instant of the held step. :class:`WorstCase` looks for the true
state ``x = x_hat + n`` (``|n_i| <= eps`` over each agent's 6-vector, the bound of
``marine_env.disturbances.EstimationNoise``) and the current that make ``h`` largest over the
step: the sphere's axis points, random points and gradient directions, then projected
finite-difference ascent.

The current is a constant field of norm ``gamma``: one direction for every vessel, or (where the
declared current model is not uniform, ``marine_env.disturbances.UNIFORM_CURRENTS``) one per
vessel. It enters ``x_dot, y_dot`` only and nothing in the model depends on the position, so the
true trajectory under a constant ``w_i`` is the one without current shifted by ``w_i t``, exactly
(RK4 adds ``h w_i`` per sub-step): each noise sample is integrated once
(``held_step.trajectory``) and every current is then a shift. ``held_step.replay`` checks a case
without that identity, each vessel integrated under its own current.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from agents.redteam_search.held_step import interleave, trajectory
from marine_env.safety import ANGLE, KEEP, PAIR, RANGE, barrier_one
from marine_env.validation import check_int, check_number, check_positive

NOISE_DIM = 12  # (n_a, n_b): the errors of a barrier's (at most two) agents


@dataclass(frozen=True)
class Geometry:
    """The barriers' shape in one scenario: the certificate's (the shield's ``h``: ``lead`` > 0
    is its bow-point pair barrier) and the env's (the paper's ``h_ij``)."""

    safety_distance: float
    fov_radius: float
    fov_half_angle: float
    keep_off: float
    pair_lead: float

    def packed(self) -> np.ndarray:
        return np.array([self.safety_distance, self.fov_radius, self.fov_half_angle,
                         self.keep_off, self.pair_lead])


@dataclass(frozen=True)
class Targets:
    """``T`` barriers of one scenario to search: kind, the true-state slots ``a`` and ``b``
    (estimates and held inputs in N and N m; ``b`` repeats ``a`` for a view barrier) and the
    point of interest of ``a``."""

    kind: np.ndarray  # (T,)
    x_a: np.ndarray  # (T, 6)
    x_b: np.ndarray  # (T, 6)
    tau_a: np.ndarray  # (T, 2)
    tau_b: np.ndarray  # (T, 2)
    poi: np.ndarray  # (T, 2)

    def __len__(self) -> int:
        return len(self.kind)

    def subset(self, index: np.ndarray) -> Targets:
        return Targets(self.kind[index], self.x_a[index], self.x_b[index], self.tau_a[index],
                       self.tau_b[index], self.poi[index])

    @property
    def dims(self) -> np.ndarray:
        """(T,) the noise components that move the barrier: 12 for a pair, 6 for a view."""
        return np.where(self.kind == PAIR, NOISE_DIM, NOISE_DIM // 2)


@dataclass(frozen=True)
class Effort:
    """How hard :class:`WorstCase` searches: ``directions`` sampled current directions,
    ``random_points`` random points of the eps-sphere, ``starts`` best screened points each
    ascended ``iterations`` times (finite differences of ``fd_step`` eps)."""

    directions: int = 16
    random_points: int = 16
    starts: int = 2
    iterations: int = 5
    fd_step: float = 0.02

    def __post_init__(self) -> None:
        for name in ("directions", "random_points", "starts", "iterations"):
            object.__setattr__(self, name, check_int(f"Effort.{name}", getattr(self, name), 1))
        object.__setattr__(self, "fd_step", check_number(
            "Effort.fd_step", self.fd_step, 0.0, 1.0, low_open=True, high_open=True))


@dataclass(frozen=True)
class SearchSettings:
    """The declared bounds ``eps``, ``gamma`` (``per_vessel``: one current direction per
    vessel, a non-uniform declared model), the held step (``dt`` on ``substeps`` RK4
    sub-steps, where ``h`` is checked) and the :class:`Effort`."""

    eps: float
    gamma: float
    per_vessel: bool
    dt: float
    substeps: int
    effort: Effort = Effort()

    def __post_init__(self) -> None:
        for name in ("eps", "gamma", "dt"):
            object.__setattr__(self, name, check_positive(
                f"SearchSettings.{name}", getattr(self, name), allow_zero=name != "dt"))
        object.__setattr__(self, "substeps", check_int("SearchSettings.substeps",
                                                       self.substeps, 1))


@dataclass
class Evaluation:
    """Per evaluated noise sample: the largest certificate ``h`` and env ``h`` over the step's
    sub-steps and the currents tried, the current ``(w_a, w_b)`` and sub-step of the former,
    and how many currents were tried."""

    value: np.ndarray  # (E,)
    env_value: np.ndarray  # (E,)
    current: np.ndarray  # (E, 4)
    step: np.ndarray  # (E,) sub-step index, 0 the start
    currents: np.ndarray  # (E,)


@dataclass
class Found:
    """The worst case found per target: the :class:`Evaluation` fields of its best noise."""

    value: np.ndarray
    env_value: np.ndarray
    noise: np.ndarray  # (T, 12)
    current: np.ndarray  # (T, 4)
    step: np.ndarray
    evaluations: np.ndarray  # (T,) noise samples integrated
    cases: np.ndarray  # (T,) (noise, current) pairs checked


def project(noise: np.ndarray, eps: float) -> np.ndarray:
    """Each agent's 6-block of ``noise`` (E, 12) scaled into the eps-ball."""
    blocks = noise.reshape(-1, 2, 6)
    norm = np.linalg.norm(blocks, axis=2, keepdims=True)
    scale = np.where(norm > eps, eps / np.maximum(norm, 1e-300), 1.0)
    return (blocks * scale).reshape(-1, NOISE_DIM)


class WorstCase:
    """The search of the module docstring for one scenario's geometry and a vessel
    (``marine_env.physics.pack_vessel``). ``objective``: what is maximized instead of the
    largest ``h`` over the step (``objective(targets, owner, noise) -> Evaluation``, e.g.
    ``first_level.FirstLevel``)."""

    def __init__(self, geometry: Geometry, vessel: np.ndarray, settings: SearchSettings,
                 rng: np.random.Generator, chunk: int = 20000, objective=None) -> None:
        self.geometry, self.vessel, self.settings, self.rng = geometry, vessel, settings, rng
        self.chunk = chunk
        self._objective = self._largest_h if objective is None else objective
        count = settings.effort.directions
        angle = 2.0 * np.pi * np.arange(count) / count
        self.directions = np.stack([np.cos(angle), np.sin(angle)], axis=1)
        self.times = np.arange(settings.substeps + 1) * (settings.dt / settings.substeps)

    def evaluate(self, targets: Targets, owner: np.ndarray, noise: np.ndarray) -> Evaluation:
        """The objective (default: the largest ``h`` over the step) of target ``owner[e]`` from
        ``x_hat + noise[e]``."""
        parts = [self._objective(targets, owner[i:i + self.chunk], noise[i:i + self.chunk])
                 for i in range(0, len(owner), self.chunk)]
        if not parts:
            return Evaluation(*(np.empty(0) for _ in range(2)), np.empty((0, 4)),
                              np.empty(0, dtype=np.int64), np.empty(0, dtype=np.int64))
        return Evaluation(*(np.concatenate([getattr(p, f) for p in parts])
                            for f in ("value", "env_value", "current", "step", "currents")))

    def _largest_h(self, targets: Targets, owner: np.ndarray, noise: np.ndarray) -> Evaluation:
        s, e = self.settings, len(owner)
        states, tau = interleave(targets.x_a[owner] + noise[:, :6],
                                 targets.x_b[owner] + noise[:, 6:], targets.tau_a[owner],
                                 targets.tau_b[owner])
        traj = trajectory(states, tau, self.vessel, s.dt, s.substeps)
        out = Evaluation(np.empty(e), np.empty(e), np.empty((e, 4)),
                         np.empty(e, dtype=np.int64), np.empty(e, dtype=np.int64))
        _step_maxima(traj, targets.kind[owner], targets.poi[owner], self.geometry.packed(),
                     s.gamma, self.times, self.directions, s.per_vessel, out.value,
                     out.env_value, out.current, out.step, out.currents)
        return out

    def screen_points(self, targets: Targets, gradients: np.ndarray) -> tuple[np.ndarray,
                                                                             np.ndarray]:
        """``(owner, noise)``: for every target the centre, the sphere's axis points, the
        ``+-`` directions of ``gradients`` (T, G, 12; per agent block) and random points."""
        eps, dims = self.settings.eps, targets.dims
        owners, points = [], []
        for t in range(len(targets)):
            d = dims[t]
            axis = np.zeros((2 * d, NOISE_DIM))
            axis[np.arange(d), np.arange(d)] = eps
            axis[d + np.arange(d), np.arange(d)] = -eps
            grads = _block_unit(gradients[t]) * eps
            grads[:, d:] = 0.0
            rand = _block_unit(self.rng.standard_normal((self.settings.effort.random_points,
                                                          NOISE_DIM))) * eps
            rand[:, d:] = 0.0
            pts = np.concatenate([np.zeros((1, NOISE_DIM)), axis, grads, -grads, rand])
            owners.append(np.full(len(pts), t))
            points.append(pts)
        if not points:
            return np.empty(0, dtype=np.int64), np.empty((0, NOISE_DIM))
        return np.concatenate(owners), np.concatenate(points)

    def search(self, targets: Targets, gradients: np.ndarray, deep: np.ndarray) -> Found:
        """The worst case per target: the screen of :meth:`screen_points`, then, for the
        targets where ``deep``, projected ascent from the ``starts`` best points."""
        s, effort, n = self.settings, self.settings.effort, len(targets)
        owner, noise = self.screen_points(targets, gradients)
        ev = self.evaluate(targets, owner, noise)
        found = Found(np.full(n, -np.inf), np.full(n, -np.inf), np.zeros((n, NOISE_DIM)),
                      np.zeros((n, 4)), np.zeros(n, dtype=np.int64),
                      np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64))
        self._keep(found, owner, noise, ev)
        chosen = np.flatnonzero(deep)
        if s.eps == 0.0 or len(chosen) == 0:
            return found
        order = np.lexsort((-ev.value, owner))  # by target, best first
        first = np.searchsorted(owner[order], chosen)  # every target has > starts points
        pick = np.concatenate([order[first + k] for k in range(effort.starts)])
        start_owner, centre, value = owner[pick], noise[pick].copy(), ev.value[pick].copy()
        step = 0.5 * s.eps
        for _ in range(effort.iterations):
            owner_fd, noise_fd, index, weight = self._stencil(targets, start_owner, centre)
            ev_fd = self.evaluate(targets, owner_fd, noise_fd)
            self._keep(found, owner_fd, noise_fd, ev_fd)
            slope = np.zeros_like(centre)
            np.add.at(slope, index, ev_fd.value[:, None] * weight)
            moved = project(centre + step * _block_unit(slope), s.eps)
            ev_new = self.evaluate(targets, start_owner, moved)
            self._keep(found, start_owner, moved, ev_new)
            better = ev_new.value > value
            centre[better], value[better] = moved[better], ev_new.value[better]
            step *= 0.6
        return found

    def _stencil(self, targets: Targets, owner: np.ndarray, centre: np.ndarray):
        """Central differences around each centre along its barrier's noise components:
        ``(owner, noise, index, weight)``, the sample of row ``r`` counting ``weight[r]``
        (``+-1 / (2 h)`` at its component) in the slope of centre ``index[r]``."""
        h = self.settings.effort.fd_step * self.settings.eps
        rows, owners, index, weights = [], [], [], []
        for i, d in enumerate(targets.dims[owner]):
            offsets = np.zeros((2 * d, NOISE_DIM))
            offsets[np.arange(d), np.arange(d)] = h
            offsets[d + np.arange(d), np.arange(d)] = -h
            rows.append(project(centre[i] + offsets, self.settings.eps))
            owners.append(np.full(2 * d, owner[i]))
            index.append(np.full(2 * d, i))
            weights.append(offsets / (2.0 * h * h))
        return (np.concatenate(owners), np.concatenate(rows), np.concatenate(index),
                np.concatenate(weights))

    @staticmethod
    def _keep(found: Found, owner: np.ndarray, noise: np.ndarray, ev: Evaluation) -> None:
        """Into ``found`` each target's best of the evaluated samples, and their counts."""
        if len(owner) == 0:
            return
        np.add.at(found.evaluations, owner, 1)
        np.add.at(found.cases, owner, ev.currents)
        order = np.lexsort((-ev.value, owner))
        owner_sorted = owner[order]
        first = order[np.r_[True, owner_sorted[1:] != owner_sorted[:-1]]]
        t = owner[first]
        better = ev.value[first] > found.value[t]
        t, first = t[better], first[better]
        found.value[t], found.noise[t] = ev.value[first], noise[first]
        found.current[t], found.step[t] = ev.current[first], ev.step[first]
        np.maximum.at(found.env_value, owner, ev.env_value)


def _block_unit(vectors: np.ndarray) -> np.ndarray:
    """Each agent's 6-block of ``vectors`` (..., 12) as a unit vector (zero blocks stay 0)."""
    blocks = vectors.reshape(vectors.shape[:-1] + (2, 6))
    norm = np.linalg.norm(blocks, axis=-1, keepdims=True)
    return np.where(norm > 1e-12, blocks / np.maximum(norm, 1e-12), 0.0).reshape(vectors.shape)


@njit(cache=True)
def _candidates(kind, start, poi, gamma, directions, per_vessel, out):
    """The currents ``(w_a, w_b)`` tried for one barrier, into ``out`` (Q, 4); returns Q: none;
    every direction as one field; where ``per_vessel``, every direction with ``w_b = -w_a``
    (a pair's relative current); the barrier's steepest direction at the start (away from
    the partner or toward the point of interest's boundary, across the bearing both ways)."""
    q = 0
    out[q, :] = 0.0
    q += 1
    if gamma == 0.0:
        return q
    for k in range(directions.shape[0]):
        wx, wy = gamma * directions[k, 0], gamma * directions[k, 1]
        out[q, 0], out[q, 1], out[q, 2], out[q, 3] = wx, wy, wx, wy
        q += 1
        if kind == PAIR and per_vessel:
            out[q, 0], out[q, 1], out[q, 2], out[q, 3] = wx, wy, -wx, -wy
            q += 1
    if kind == PAIR:
        dx, dy = start[0, 0] - start[1, 0], start[0, 1] - start[1, 1]
    else:
        dx, dy = start[0, 0] - poi[0], start[0, 1] - poi[1]
    norm = np.hypot(dx, dy)
    if norm < 1e-12:
        return q
    ux, uy = gamma * dx / norm, gamma * dy / norm
    if kind == PAIR and per_vessel:  # closing the pair
        out[q, 0], out[q, 1], out[q, 2], out[q, 3] = -ux, -uy, ux, uy
        q += 1
    elif kind == RANGE or kind == KEEP:  # out of range / onto the point
        sign = 1.0 if kind == RANGE else -1.0
        out[q, 0], out[q, 1] = sign * ux, sign * uy
        out[q, 2], out[q, 3] = out[q, 0], out[q, 1]
        q += 1
    elif kind == ANGLE:  # across the bearing
        for sign in (1.0, -1.0):
            out[q, 0], out[q, 1] = -sign * uy, sign * ux
            out[q, 2], out[q, 3] = out[q, 0], out[q, 1]
            q += 1
    return q


@njit(cache=True)
def _step_maxima(traj, kind, poi, geo, gamma, times, directions, per_vessel, value, env_value,
                 current, step, count):
    """Per sample ``e`` (rows ``2e``, ``2e + 1`` of ``traj``): the largest certificate and env
    barrier over the sub-steps and the currents of :func:`_candidates`, with that current and
    sub-step, and the number of currents tried."""
    d_s, radius, alpha, keep, lead = geo[0], geo[1], geo[2], geo[3], geo[4]
    local, local_poi = np.empty((2, 6)), np.zeros((2, 2))
    grad, hess = np.empty(6), np.empty((6, 6))
    w = np.empty((2 * directions.shape[0] + 4, 4))
    for e in range(kind.shape[0]):
        k = kind[e]
        local_poi[0, 0], local_poi[0, 1] = poi[e, 0], poi[e, 1]
        local[0, :], local[1, :] = traj[0, 2 * e], traj[0, 2 * e + 1]
        n_w = _candidates(k, local, poi[e], gamma, directions, per_vessel, w)
        best, best_env = -np.inf, -np.inf
        for q in range(n_w):
            for j in range(times.shape[0]):
                local[0, :], local[1, :] = traj[j, 2 * e], traj[j, 2 * e + 1]
                local[0, 0] += w[q, 0] * times[j]
                local[0, 1] += w[q, 1] * times[j]
                local[1, 0] += w[q, 2] * times[j]
                local[1, 1] += w[q, 3] * times[j]
                h = barrier_one(k, 0, 1, local, local_poi, d_s, radius, alpha, keep, lead, grad,
                                hess)
                h_env = h
                if k == PAIR and lead > 0.0:
                    h_env = barrier_one(k, 0, 1, local, local_poi, d_s, radius, alpha, keep,
                                        0.0, grad, hess)
                if h > best:
                    best = h
                    current[e, :] = w[q]
                    step[e] = j
                best_env = max(best_env, h_env)
        value[e], env_value[e], count[e] = best, best_env, n_w
