"""Lipschitz bounds behind the certified guarantee, as constants on a declared domain (paper
Assumption 3: ``l`` on a compact domain D).

The guarantee of one step (``shields.wrapper``) needs, per barrier kind,

- ``l_h_bar``: ``|h_bar(x) - h_bar(x_hat)| <= l_h_bar * eps`` and
- ``l_row``: ``|r(x, tau) - r(x_hat, tau)| <= l_row * |x - x_hat|`` for every ``tau`` in the box,
  where ``r = L_f h_bar + L_g h_bar tau + gamma |dh_bar/dp|`` bounds ``d h_bar / dt``,

with norms summed over the (one or two) agents of the barrier, each of whose estimate is off by at
most ``eps``; and ``xdot_max >= |X_dot|`` per agent, for the sampled-data margin
``1/2 l_row xdot_max dt``.

Domain D: positions anywhere (the barriers depend on relative positions only), any heading, body
speeds ``|u| <= u_max``, ``|v| <= v_max``, ``|r| <= r_max`` and barriers at most slightly outside
their safe sets (pair distance ``>= 0.8 d_s``, range ``<= 1.1 R``, view angle ``<= 1.1 alpha``,
``>= rho_min`` from the point of interest). The constants are the largest gradient norms over
``n`` seeded samples of D (``h_bar``'s gradient is analytic; ``r``'s by central differences — at
construction only, never in the step), times a safety factor. ``tests/test_lipschitz.py`` checks
them on fresh samples.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np

from marine_env.safety import (
    KIND_NAMES,
    N_KINDS,
    BarrierLayout,
    SafetySpec,
    upper_bound_and_radius,
)
from marine_env.vessel import VesselParams, derivative
from shields.rd2 import barrier_terms

MAX_PAIR_DISTANCE = 30.0  # m; pairs farther apart are outside D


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

    def contains(self, states: np.ndarray, eps: float) -> np.ndarray:
        """Agents whose whole eps-ball of speeds lies in D, (N,) bool."""
        return ((np.abs(states[:, 3]) + eps <= self.u_max)
                & (np.abs(states[:, 4]) + eps <= self.v_max)
                & (np.abs(states[:, 5]) + eps <= self.r_max))


@dataclass(frozen=True)
class LipschitzBounds:
    """Constants per barrier kind (``marine_env.safety.KIND_NAMES``) and per bin of the barrier's
    radius ``g``
    (pair distance, or range to the point of interest), already widened over the bins that the
    eps-ball and one step of motion can reach; and ``xdot_max``."""

    bin_width: float
    l_h_bar: np.ndarray  # (kinds, B)
    l_row: np.ndarray  # (kinds, B)
    row_rate: np.ndarray  # (kinds, B): sup |d r / dt| along the motion (sampled-data margin)
    xdot_max: float

    def per_barrier(self, kind: np.ndarray, radius: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(l_h_bar, l_row, row_rate)`` for barriers of ``kind`` at estimated radius
        ``radius``; ``inf`` outside the calibrated domain (nothing is certified there)."""
        b = np.minimum((radius / self.bin_width).astype(np.intp), self.l_row.shape[1])
        return tuple(self._padded[:, kind, b])

    @property
    def tables(self) -> np.ndarray:
        """(3, kinds, B+1): l_h_bar, l_row, row_rate by kind and bin, inf in the extra last
        bin."""
        return self._padded

    @cached_property
    def _padded(self) -> np.ndarray:
        """The three tables stacked, with one extra bin of inf past the last."""
        tables = np.stack([self.l_h_bar, self.l_row, self.row_rate])
        return np.concatenate([tables, np.full((3, N_KINDS, 1), np.inf)], axis=2)


def barrier_radius(states: np.ndarray, spec: SafetySpec, layout: BarrierLayout) -> np.ndarray:
    """The radius ``g`` each barrier's constants are binned by: pair distance, or range from the
    point of interest (K,)."""
    return upper_bound_and_radius(states, 0.0, spec, layout)[1]


def sample_domain(spec: SafetySpec, domain: SafetyDomain, n: int, rng: np.random.Generator):
    """``n`` independent pairs of agents in D: states (2n, 6), a layout pairing (2i, 2i+1) and a
    spec with a point of interest per agent. Returns ``(states, layout, spec)``."""
    m = 2 * n
    states = np.empty((m, 6))
    states[:, 0:2] = rng.uniform(-10.0, 10.0, size=(m, 2))
    states[:, 2] = rng.uniform(-np.pi, np.pi, size=m)
    states[:, 3] = rng.uniform(-domain.u_max, domain.u_max, size=m)
    states[:, 4] = rng.uniform(-domain.v_max, domain.v_max, size=m)
    states[:, 5] = rng.uniform(-domain.r_max, domain.r_max, size=m)
    # partner of each even agent at distance in [0.8 d_s, 0.8 d_s + 20 m]
    dist = rng.uniform(0.8 * spec.safety_distance, MAX_PAIR_DISTANCE, size=n)
    angle = rng.uniform(-np.pi, np.pi, size=n)
    states[1::2, 0:2] = states[0::2, 0:2] + dist[:, None] * np.stack(
        [np.cos(angle), np.sin(angle)], axis=1)
    # point of interest: range in [rho_min, 1.1 R], bearing within 1.1 alpha of the heading
    rho = rng.uniform(domain.rho_min, 1.1 * spec.fov_radius, size=m)
    bearing = states[:, 2] + rng.uniform(-1.1, 1.1, size=m) * spec.fov_half_angle
    poi = states[:, 0:2] + rho[:, None] * np.stack([np.cos(bearing), np.sin(bearing)], axis=1)
    sampled = SafetySpec(goals=np.zeros((m, 2)), poi=poi, fov_radius=spec.fov_radius,
                         fov_half_angle=spec.fov_half_angle,
                         safety_distance=spec.safety_distance, goal_level=spec.goal_level,
                         c1=spec.c1, c2=spec.c2, goal_blend_radius=spec.goal_blend_radius,
                         keep_off=spec.keep_off)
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


def calibrate(spec: SafetySpec, vessel: VesselParams, gamma: float, gain: float, sigma: float,
              domain: SafetyDomain, n: int, seed: int, safety: float, eps: float, dt: float,
              bin_width: float = 0.5) -> LipschitzBounds:
    """Estimate the binned constants on D from ``n`` seeded samples (module docstring)."""
    rng = np.random.default_rng(seed)
    states, layout, sampled = sample_domain(spec, domain, n, rng)
    tau = vessel.tau_max * rng.choice([-1.0, 1.0], size=(states.shape[0], 2))
    terms = barrier_terms(states, sampled, layout, vessel, gamma, gain, sigma)
    grad = terms.grad_h_bar
    l_h_bar = np.linalg.norm(grad[:, :6], axis=1) + np.linalg.norm(grad[:, 6:], axis=1)
    l_row = row_gradient_norms(states, tau, sampled, layout, vessel, gamma, gain, sigma)
    angle = rng.uniform(-np.pi, np.pi, size=states.shape[0])
    current = gamma * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    flow = derivative(states, tau, current, vessel)
    xdot_max = safety * float(np.linalg.norm(flow, axis=1).max())
    step = 1e-6
    rate = np.abs(row_value(states + step * flow, tau, sampled, layout, vessel, gamma, gain, sigma)
                  - row_value(states - step * flow, tau, sampled, layout, vessel, gamma, gain,
                              sigma)) / (2 * step)
    radius = barrier_radius(states, sampled, layout)
    n_bins = int(np.ceil(max(MAX_PAIR_DISTANCE, 1.1 * spec.fov_radius) / bin_width)) + 1
    bins = np.minimum((radius / bin_width).astype(int), n_bins - 1)
    counts = np.zeros((N_KINDS, n_bins))
    tables = np.zeros((3, N_KINDS, n_bins))  # (quantity, kind, bin)
    for kind in range(len(KIND_NAMES)):
        sel = layout.kind == kind
        np.add.at(counts[kind], bins[sel], 1)
        for q, values in enumerate((l_h_bar, l_row, rate)):
            np.maximum.at(tables[q, kind], bins[sel], values[sel])
    # widen: the true radius may differ by 2 eps, and moves by up to 2 |p_dot| dt in a step
    speed = float(np.linalg.norm(flow[:, 0:2], axis=1).max())
    reach = int(np.ceil((2 * eps + 2 * speed * dt) / bin_width)) + 1
    wide = tables.copy()
    for shift in range(1, reach + 1):
        wide[..., shift:] = np.maximum(wide[..., shift:], tables[..., :-shift])
        wide[..., :-shift] = np.maximum(wide[..., :-shift], tables[..., shift:])
    wide[:, counts == 0] = np.inf  # bins outside D for that kind (e.g. pairs closer than 0.8 d_s)
    wide *= safety
    return LipschitzBounds(bin_width=bin_width, l_h_bar=wide[0], l_row=wide[1],
                           row_rate=wide[2], xdot_max=xdot_max)


@lru_cache(maxsize=64)
def cached_calibration(safety_distance: float, fov_radius: float, fov_half_angle: float,
                       keep_off: float, vessel: VesselParams, gamma: float, gain: float,
                       sigma: float, domain: SafetyDomain, n: int, seed: int, safety: float,
                       eps: float, dt: float) -> LipschitzBounds:
    """:func:`calibrate` memoized on everything the constants depend on."""
    spec = SafetySpec(goals=np.zeros((1, 2)), poi=np.zeros((1, 2)), fov_radius=fov_radius,
                      fov_half_angle=fov_half_angle, safety_distance=safety_distance,
                      goal_level=1.0, c1=1.0, c2=1.0, goal_blend_radius=1.0, keep_off=keep_off)
    return calibrate(spec, vessel, gamma, gain, sigma, domain, n, seed, safety, eps, dt)
