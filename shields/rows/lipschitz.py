"""Lipschitz bounds behind the certified guarantee, as constants on a declared domain (paper
Assumption 3: ``l`` on a compact domain D).

The guarantee of one step (``shields.wrapper``) needs, per barrier kind,

- ``l_h_bar``: ``|h_bar(x) - h_bar(x_hat)| <= l_h_bar * eps`` and
- ``l_row``: ``|r(x, tau) - r(x_hat, tau)| <= l_row * |x - x_hat|`` for every ``tau`` in the box,
  where ``r = L_f h_bar + L_g h_bar tau + gamma |dh_bar/dp|`` bounds ``d h_bar / dt``,

with norms summed over the (one or two) agents of the barrier, each of whose estimate is off by at
most ``eps``; and ``M >= |d r / dt|`` along the motion, for the sampled-data margin ``1/2 M dt``.

The constants are local in two coordinates: the barrier's radius (pair distance, or range to the
point of interest; bins of ``bin_width``) and the speed level of its agents over the step,
``level = max_c (|nu_c| + eps + dt a_c) / nu_c,max`` over ``nu = (u, v, r)`` with ``a_c`` a bound
on ``|nu_c_dot|`` at the state under any input (:func:`reach_level`). Speed cells are nested:
cell ``j`` holds every state with ``level <= SPEED_EDGES[j]``, calibrated on D with its speeds
scaled by that edge. The row's rate grows about quadratically with speed (measured: pairs at
3 m, 38 at 10 % of the top speeds against 570 at 100 %), so a slow vessel near a barrier gets a
margin about 15 times smaller than the global worst case.

Domain D: positions anywhere (the barriers depend on relative positions only), any heading, body
speeds ``|u| <= u_max``, ``|v| <= v_max``, ``|r| <= r_max`` and barriers at most slightly outside
their safe sets (pair distance ``>= 0.8 d_s``, range ``<= 1.1 R``, view angle ``<= 1.1 alpha``,
``>= rho_min`` from the point of interest). The constants are the largest gradient norms over
``n`` seeded samples per speed cell (``h_bar``'s gradient is analytic; ``r``'s by central
differences — at construction only, never in the step), a third of the speed components at the
cell's corners (where the rates peak), times a safety factor. ``tests/test_lipschitz.py``
checks them on fresh corner-biased samples.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property, lru_cache

import numpy as np
from numba import njit

from marine_env.physics import derivative_kernel, pack_vessel
from marine_env.safety import (
    KIND_NAMES,
    N_KINDS,
    BarrierLayout,
    SafetySpec,
    upper_bound_and_radius,
)
from marine_env.vessel import VesselParams, derivative
from shields.rows.rd2 import barrier_terms

MAX_PAIR_DISTANCE = 30.0  # m; pairs farther apart are outside D
#: Upper edges of the nested speed cells, as fractions of the domain's speed bounds.
SPEED_EDGES = (0.2, 0.3, 0.4, 0.55, 0.75, 1.0)  # one step's reach alone is ~0.16
#: Probability that a sampled speed component sits at a corner (+- its bound).
CORNER_FRACTION = 1.0 / 3.0


@dataclass(frozen=True)
class SafetyDomain:
    """The declared domain D (see module docstring)."""

    u_max: float
    v_max: float
    r_max: float
    rho_min: float = 1.0

    @classmethod
    def for_vessel(cls, vessel: VesselParams) -> SafetyDomain:
        u_top, r_top = vessel.terminal_speeds()
        return cls(u_max=1.2 * u_top, v_max=0.5 * u_top, r_max=min(1.2 * r_top, 1.5))

    def scaled(self, fraction: float) -> SafetyDomain:
        """D with its speed bounds scaled by ``fraction`` (a speed cell)."""
        return SafetyDomain(self.u_max * fraction, self.v_max * fraction, self.r_max * fraction,
                            self.rho_min)

    @property
    def speed_bounds(self) -> np.ndarray:
        return np.array([self.u_max, self.v_max, self.r_max])

    def contains(self, states: np.ndarray, eps: float) -> np.ndarray:
        """Agents whose whole eps-ball of speeds lies in D, (N,) bool."""
        return ((np.abs(states[:, 3]) + eps <= self.u_max)
                & (np.abs(states[:, 4]) + eps <= self.v_max)
                & (np.abs(states[:, 5]) + eps <= self.r_max))


def reach_level(states: np.ndarray, eps: float, dt: float, vessel: VesselParams,
                domain: SafetyDomain, safety: float = 1.5) -> np.ndarray:
    """Per agent, the largest speed level (fraction of D's speed bounds) that the true state can
    reach within the step: ``max_c (|nu_c| + eps + dt a_c) / nu_c,max``, with ``a_c`` the drift's
    ``|nu_c_dot|`` at ``states`` plus the input's reach, times ``safety`` (N,)."""
    return _reach_kernel(np.ascontiguousarray(states, dtype=np.float64), float(eps), float(dt),
                         pack_vessel(vessel), vessel.tau_max, domain.speed_bounds, float(safety))


@njit(cache=True)
def _reach_kernel(states, eps, dt, vp, tau_max, bounds, safety):
    n = states.shape[0]
    f = np.empty((n, 6))
    derivative_kernel(states, np.zeros((n, 2)), np.zeros((n, 2)), vp, f)  # drift f(X)
    out = np.empty(n)
    for i in range(n):
        level = 0.0
        for c in range(3):
            accel = abs(f[i, 3 + c])
            if c == 0:
                accel += tau_max[0] / vp[0]  # tau_u / m11
            elif c == 2:
                accel += tau_max[1] / vp[2]  # tau_r / m33
            level = max(level, (abs(states[i, 3 + c]) + eps + safety * dt * accel) / bounds[c])
        out[i] = level
    return out


@dataclass(frozen=True)
class LipschitzBounds:
    """Constants per barrier kind (``marine_env.safety.KIND_NAMES``), speed cell
    (``speed_edges``) and bin of the barrier's radius ``g`` (pair distance, or range to the point
    of interest), already widened over the bins that the eps-ball and one step of motion can
    reach; and ``xdot_max``."""

    bin_width: float
    speed_edges: tuple
    l_h_bar: np.ndarray  # (kinds, cells, B)
    l_row: np.ndarray  # (kinds, cells, B)
    row_rate: np.ndarray  # (kinds, cells, B): sup |d r / dt| along the motion (sampled data)
    h_bar_curvature: np.ndarray  # (kinds, cells, B): sup |d^2 h_bar / dX^2| (spectral norm)
    xdot_max: float

    def speed_cell(self, level: np.ndarray, clamp: bool = False) -> np.ndarray:
        """Index of the smallest speed cell holding ``level``; above the last edge
        ``len(speed_edges)`` (all inf: outside D), or with ``clamp`` the last cell (the QP's
        margins stay those of the fastest calibrated cell; nothing is certified there)."""
        cell = np.searchsorted(np.asarray(self.speed_edges), level, side="left")
        return np.minimum(cell, len(self.speed_edges) - 1) if clamp else cell

    def per_barrier(self, kind: np.ndarray, radius: np.ndarray, cell: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(l_h_bar, l_row, row_rate, h_bar_curvature)`` for barriers of ``kind`` at
        estimated radius ``radius`` in speed ``cell`` (default: the whole domain); ``inf``
        outside the calibrated domain (nothing is certified there)."""
        b = np.minimum((radius / self.bin_width).astype(np.intp), self.l_row.shape[2])
        cell = np.full(len(kind), len(self.speed_edges) - 1) if cell is None else cell
        return tuple(self._padded[:, kind, cell, b])

    @cached_property
    def finite_bins(self) -> np.ndarray:
        """(2, kinds, cells+1): the first and last radius bin of each kind and speed cell where
        every constant is finite (the last, inf, bin where none is). The QP's margins clamp the
        radius bin into this range (``shields.rows.margins``): a barrier estimated just outside the
        calibrated radii, e.g. a pair below ``0.8 d_s`` plus the widening, keeps the margins of
        the nearest calibrated bin instead of none."""
        finite = np.all(np.isfinite(self._padded), axis=0)  # (kinds, cells+1, B+1)
        last = finite.shape[2] - 1
        out = np.full((2,) + finite.shape[:2], last, dtype=np.int64)
        for kind, cell in zip(*np.nonzero(finite.any(axis=2))):
            bins = np.flatnonzero(finite[kind, cell])
            out[:, kind, cell] = bins[0], bins[-1]
        return out

    @property
    def tables(self) -> np.ndarray:
        """(4, kinds, cells+1, B+1): l_h_bar, l_row, row_rate, h_bar_curvature by kind, speed
        cell and bin, inf in the extra last cell and bin."""
        return self._padded

    @cached_property
    def _padded(self) -> np.ndarray:
        """The four tables stacked, with one extra cell and bin of inf past the last."""
        tables = np.stack([self.l_h_bar, self.l_row, self.row_rate, self.h_bar_curvature])
        q, k, c, b = tables.shape
        out = np.full((q, k, c + 1, b + 1), np.inf)
        out[:, :, :c, :b] = tables
        return out


def barrier_radius(states: np.ndarray, spec: SafetySpec, layout: BarrierLayout) -> np.ndarray:
    """The radius ``g`` each barrier's constants are binned by: pair distance, or range from the
    point of interest (K,)."""
    return upper_bound_and_radius(states, 0.0, spec, layout)[1]


def sample_domain(spec: SafetySpec, domain: SafetyDomain, n: int, rng: np.random.Generator,
                  corner_fraction: float = CORNER_FRACTION):
    """``n`` independent pairs of agents in D: states (2n, 6), a layout pairing (2i, 2i+1) and a
    spec with a point of interest per agent; each speed component at a corner of D with
    probability ``corner_fraction``. Returns ``(states, layout, spec)``."""
    m = 2 * n
    states = np.empty((m, 6))
    states[:, 0:2] = rng.uniform(-10.0, 10.0, size=(m, 2))
    states[:, 2] = rng.uniform(-np.pi, np.pi, size=m)
    bound = domain.speed_bounds
    speeds = rng.uniform(-1.0, 1.0, size=(m, 3))
    corner = rng.uniform(size=(m, 3)) < corner_fraction  # where the rates peak
    speeds[corner] = np.sign(speeds[corner])
    states[:, 3:6] = speeds * bound
    # partner of each even agent at distance in [0.8 d_s, 0.8 d_s + 20 m]
    dist = rng.uniform(0.8 * spec.safety_distance, MAX_PAIR_DISTANCE, size=n)
    angle = rng.uniform(-np.pi, np.pi, size=n)
    states[1::2, 0:2] = states[0::2, 0:2] + dist[:, None] * np.stack(
        [np.cos(angle), np.sin(angle)], axis=1)
    # point of interest: range in [rho_min, 1.1 R], bearing within 1.1 alpha of the heading
    rho = rng.uniform(domain.rho_min, 1.1 * spec.fov_radius, size=m)
    bearing = states[:, 2] + rng.uniform(-1.1, 1.1, size=m) * spec.fov_half_angle
    poi = states[:, 0:2] + rho[:, None] * np.stack([np.cos(bearing), np.sin(bearing)], axis=1)
    sampled = replace(spec, goals=np.zeros((m, 2)), poi=poi)
    layout = BarrierLayout(m, pair_list=tuple((2 * i, 2 * i + 1) for i in range(n)))
    return states, layout, sampled


def row_value(states, tau, spec, layout, vessel, gamma, gain, sigma) -> np.ndarray:
    """``r(X, tau) = L_f h_bar + L_g h_bar tau + gamma |dh_bar/dp|`` for every barrier."""
    terms = barrier_terms(states, spec, layout, vessel, gamma, gain, sigma)
    tau_ab = np.concatenate([tau[layout.agent_a], tau[layout.agent_b]], axis=1)
    tau_ab[:, 2:] *= layout.has_b[:, None]
    return terms.lf_h_bar + np.einsum("kc,kc->k", terms.lg_h_bar, tau_ab) + terms.push_h_bar


def row_gradient_norms(states, tau, spec, layout, vessel, gamma, gain, sigma, step=1e-6):
    """``|dr/dX_a| + |dr/dX_b|`` per barrier by central differences (calibration only)."""
    m = states.shape[0]
    parity = np.arange(m) % 2
    grads = np.zeros((layout.n_barriers, 2, 6))
    for side in (0, 1):
        movers = parity == side
        for c in range(6):
            delta = np.zeros_like(states)
            delta[movers, c] = step
            diff = (row_value(states + delta, tau, spec, layout, vessel, gamma, gain, sigma)
                    - row_value(states - delta, tau, spec, layout, vessel, gamma, gain, sigma))
            grads[:, side, c] = diff / (2 * step)
    # pair barrier k=(2i, 2i+1): slot a moves with side 0, slot b with side 1; a view barrier of
    # agent i moves only with its own parity
    own_side = parity[layout.agent_a]
    norm_a = np.linalg.norm(grads[np.arange(layout.n_barriers), own_side], axis=1)
    norm_b = np.where(layout.has_b, np.linalg.norm(grads[:, 1], axis=1), 0.0)
    return norm_a + norm_b


def h_bar_curvature(states, spec, layout, vessel, gamma, gain, sigma, step=1e-5):
    """The spectral norm of ``d^2 h_bar / dX^2`` over the joint state ``(X_a, X_b)`` of each
    barrier's agents (K,), by central differences of the analytic gradient (calibration only)."""
    parity = np.arange(states.shape[0]) % 2
    k = layout.n_barriers
    hess = np.zeros((k, 12, 12))
    own_side = parity[layout.agent_a]
    for side in (0, 1):
        movers = parity == side
        # a pair (2i, 2i+1) moves slot a with side 0 and slot b with side 1; a view barrier of
        # agent i moves only with its own parity
        moved = layout.has_b | (own_side == side)
        for c in range(6):
            delta = np.zeros_like(states)
            delta[movers, c] = step
            column = (barrier_terms(states + delta, spec, layout, vessel, gamma, gain,
                                    sigma).grad_h_bar
                      - barrier_terms(states - delta, spec, layout, vessel, gamma, gain,
                                      sigma).grad_h_bar) / (2 * step)
            index = np.where(layout.has_b, 6 * side + c, c)
            hess[moved, :, index[moved]] = column[moved]
    hess = 0.5 * (hess + np.transpose(hess, (0, 2, 1)))
    return np.linalg.norm(hess, ord=2, axis=(1, 2))


def calibrate(spec: SafetySpec, vessel: VesselParams, gamma: float, gain: float, sigma: float,
              domain: SafetyDomain, n: int, seed: int, safety: float, eps: float, dt: float,
              bin_width: float = 0.5, speed_edges: tuple = SPEED_EDGES) -> LipschitzBounds:
    """Estimate the binned constants from ``n / 2`` seeded samples per speed cell (module
    docstring)."""
    rng = np.random.default_rng(seed)
    n_bins = int(np.ceil(max(MAX_PAIR_DISTANCE, 1.1 * spec.fov_radius) / bin_width)) + 1
    cells, xdot_max, speed = [], 0.0, 0.0
    for edge in speed_edges:
        tables, counts, flow = _cell_tables(spec, vessel, gamma, gain, sigma,
                                            domain.scaled(edge), max(n // 2, 50), rng,
                                            bin_width, n_bins)
        xdot_max = max(xdot_max, float(np.linalg.norm(flow, axis=1).max()))
        speed = max(speed, float(np.linalg.norm(flow[:, 0:2], axis=1).max()))
        tables[:, counts == 0] = np.nan  # bins outside D for that kind (e.g. pairs < 0.8 d_s)
        cells.append(tables)
    tables = np.fmax.accumulate(np.stack(cells, axis=2), axis=2)  # nested cells: monotone
    tables = np.where(np.isnan(tables), np.inf, tables)
    # widen: the true radius may differ by 2 eps, and moves by up to 2 |p_dot| dt in a step
    reach = int(np.ceil((2 * eps + 2 * speed * dt) / bin_width)) + 1
    wide = tables.copy()
    for shift in range(1, reach + 1):
        wide[..., shift:] = np.maximum(wide[..., shift:], tables[..., :-shift])
        wide[..., :-shift] = np.maximum(wide[..., :-shift], tables[..., shift:])
    wide *= safety
    return LipschitzBounds(bin_width=bin_width, speed_edges=tuple(speed_edges), l_h_bar=wide[0],
                           l_row=wide[1], row_rate=wide[2], h_bar_curvature=wide[3],
                           xdot_max=safety * xdot_max)


def _cell_tables(spec, vessel, gamma, gain, sigma, domain, n, rng, bin_width, n_bins):
    """Largest ``l_h_bar``, ``l_row``, row rate and ``h_bar``'s curvature per (kind, radius bin)
    over ``n`` samples of ``domain``; also the sample counts and the sampled flows."""
    states, layout, sampled = sample_domain(spec, domain, n, rng)
    tau = vessel.tau_max * rng.choice([-1.0, 1.0], size=(states.shape[0], 2))
    inner = rng.uniform(size=tau.shape[0]) < 0.25  # a quarter of the inputs inside the box
    tau[inner] *= rng.uniform(-1.0, 1.0, size=(inner.sum(), 2))
    terms = barrier_terms(states, sampled, layout, vessel, gamma, gain, sigma)
    grad = terms.grad_h_bar
    l_h_bar = np.linalg.norm(grad[:, :6], axis=1) + np.linalg.norm(grad[:, 6:], axis=1)
    l_row = row_gradient_norms(states, tau, sampled, layout, vessel, gamma, gain, sigma)
    angle = rng.uniform(-np.pi, np.pi, size=states.shape[0])
    current = gamma * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    flow = derivative(states, tau, current, vessel)
    step = 1e-6
    rate = np.abs(row_value(states + step * flow, tau, sampled, layout, vessel, gamma, gain, sigma)
                  - row_value(states - step * flow, tau, sampled, layout, vessel, gamma, gain,
                              sigma)) / (2 * step)
    radius = barrier_radius(states, sampled, layout)
    bins = np.minimum((radius / bin_width).astype(int), n_bins - 1)
    counts = np.zeros((N_KINDS, n_bins))
    curvature = h_bar_curvature(states, sampled, layout, vessel, gamma, gain, sigma)
    tables = np.zeros((4, N_KINDS, n_bins))  # (quantity, kind, bin)
    for kind in range(len(KIND_NAMES)):
        sel = layout.kind == kind
        np.add.at(counts[kind], bins[sel], 1)
        for q, values in enumerate((l_h_bar, l_row, rate, curvature)):
            np.maximum.at(tables[q, kind], bins[sel], values[sel])
    return tables, counts, flow


@dataclass(frozen=True)
class CalibrationCase:
    """Everything the constants of :func:`calibrate` depend on (hashable, so that random
    scenarios with the same barrier geometry share one calibration): the barriers' shape
    (``marine_env.safety.SafetySpec`` less the goals and the point of interest, which only
    shift ``h``), the model and the options of the calibration."""

    safety_distance: float
    fov_radius: float
    fov_half_angle: float
    keep_off: float
    view_decel: float
    pair_lead: float
    view_munk: float
    uniform_current: bool
    vessel: VesselParams
    gamma: float
    gain: float
    sigma: float
    domain: SafetyDomain
    samples: int
    seed: int
    safety: float
    eps: float
    dt: float


@lru_cache(maxsize=64)
def cached_calibration(case: CalibrationCase) -> LipschitzBounds:
    """:func:`calibrate` of ``case``, memoized."""
    spec = SafetySpec(goals=np.zeros((1, 2)), poi=np.zeros((1, 2)), fov_radius=case.fov_radius,
                      fov_half_angle=case.fov_half_angle, safety_distance=case.safety_distance,
                      goal_level=1.0, c1=1.0, c2=1.0, goal_blend_radius=1.0,
                      keep_off=case.keep_off, view_decel=case.view_decel,
                      pair_lead=case.pair_lead, view_munk=case.view_munk,
                      uniform_current=case.uniform_current)
    return calibrate(spec, case.vessel, case.gamma, case.gain, case.sigma, case.domain,
                     case.samples, case.seed, case.safety, case.eps, case.dt)
