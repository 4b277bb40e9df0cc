"""The filter's rows stage in one compiled call: barrier terms (``shields.rows.rd2``), the barriers'
upper bounds over the eps-ball (``marine_env.safety``), the reach level and speed cells
(``shields.rows.lipschitz``), the margins (``shields.rows.margins``), the goal CLF's terms and its
paper
row's right-hand side and ``V_hat`` (``shields.rows.clf.clf_rows``, eq. C2).

The kernels are those of the modules named, called unchanged from one ``njit`` function: at
small N the stage's compiled work is a few microseconds and each kernel's call from Python
(dispatch, boxing) cost more than its work (``scripts.bench_rows``: 36-38 µs for the stage at
N = 4, of which ~5 µs compiled). ``tests/test_rows_stage.py`` checks it against the kernels
called one by one.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from marine_env.physics import pack_vessel
from marine_env.safety import PAIR, BarrierLayout, SafetySpec, _clf_kernel, _upper_bound_kernel
from shields.rows.clf import _clf_rows
from shields.rows.lipschitz import LipschitzBounds, SafetyDomain, _reach_kernel
from shields.rows.margins import local_view_margins, row_margins
from shields.rows.rd2 import (
    BarrierTerms,
    ClfTerms,
    _barrier_terms_kernel,
    _clf_lie,
    _clf_second_order,
)
from shields.rows.speed_limit import surge_floor

#: ``shields.rows.lipschitz.reach_level``'s default safety factor on a step's accelerations.
REACH_SAFETY = 1.5


class RowsStage:
    """The packed inputs of one model and layout (cached by the filter), called per step.

    ``backstop``: the spec and constants of the paper's pair row (``pair_lead = 0``) where
    ``spec`` has bow points (``ShieldConfig.pair_backstop``): a pair whose bow-point row is out
    of its set at ``x_hat`` (``h_hat > 0`` or ``h_bar_hat > 0``) and whose paper row is inside
    its own takes the paper row's columns for that step (:meth:`packs`).
    """

    def __init__(self, spec: SafetySpec, layout: BarrierLayout, vessel, gamma: float,
                 gain: float, sigma: float, eps: float, dt: float, domain: SafetyDomain,
                 bounds: LipschitzBounds, full: bool, sampled_data: bool,
                 clf_constants: tuple[float, float, float, float],
                 backstop: tuple[SafetySpec, LipschitzBounds] | None = None,
                 view_local: float = 0.0, reverse: tuple[float, float] = (0.0, 0.0)) -> None:
        """``clf_constants``: ``(goal_level, alpha, gamma_1, gamma_2)`` of the CLF row;
        ``view_local > 0``: the braking view rows' QP and certified margins are their largest
        change over the box the true state can hold within the step
        (``shields.rows.margins.view_step_change``, accelerations times ``view_local``) where that
        is below the tables'; ``reverse``: ``(u_rev, k)`` of the reverse-speed limit
        (``shields.rows.speed_limit``; ``u_rev = 0``: off)."""
        self.layout, self.bounds = layout, bounds

        def pack(spec: SafetySpec, bounds: LipschitzBounds) -> tuple:
            scalars = np.array([  # one array: each argument of a compiled call costs its dispatch
                spec.safety_distance, spec.fov_radius, spec.fov_half_angle, spec.keep_off,
                spec.view_decel, gamma, gain, sigma, eps, dt, REACH_SAFETY, bounds.bin_width,
                spec.c1, spec.c2, float(spec.goal_blend_radius) ** 2, *clf_constants,
                spec.pair_lead, spec.view_munk, float(spec.uniform_current), view_local,
                *reverse],
                dtype=np.float64)
            return (
                layout.kind, layout.agent_a, layout.agent_b, np.ascontiguousarray(spec.poi),
                pack_vessel(vessel), np.asarray(vessel.tau_max, dtype=np.float64),
                domain.speed_bounds, np.asarray(bounds.speed_edges, dtype=np.float64),
                bounds.tables, bounds.finite_bins,
                np.ascontiguousarray(spec.goals, dtype=np.float64), scalars, bool(full),
                bool(sampled_data))

        self.args = pack(spec, bounds)
        use = backstop is not None and spec.pair_lead > 0.0 and layout.n_pairs > 0
        self.backstop_args = pack(*backstop) if use else None
        self.pairs = np.flatnonzero(layout.kind == PAIR) if use else None

    def __call__(self, x_hat: np.ndarray):
        """``(BarrierTerms, ClfTerms, cbf_rhs, h_bar_hat, certified_margin, s, qp_margin,
        h_hat, level, (clf_rhs, v_hat))`` at ``x_hat``: :meth:`split` of :meth:`packs`."""
        return self.split(self.packs(x_hat))

    def packs(self, x_hat: np.ndarray) -> tuple:
        """The six packed arrays of :func:`_rows_kernel` at ``x_hat`` (every array a compiled
        call returns is boxed apart: the vectors are rows of a few); with a backstop, the
        switched pairs' barrier columns are the paper row's (class docstring)."""
        x = np.ascontiguousarray(x_hat, dtype=np.float64)
        packs = _rows_kernel(x, *self.args)
        if self.backstop_args is None:
            return packs
        per_barrier = packs[0]
        pairs = self.pairs
        out = pairs[(per_barrier[6, pairs] > 0.0) | (per_barrier[10, pairs] > 0.0)]
        if not len(out):
            return packs
        kind, agent_a, agent_b, *rest = self.backstop_args  # the paper row of those pairs only
        plain = _rows_kernel(x, kind[out], agent_a[out], agent_b[out], *rest)
        inside = (plain[0][6] <= 0.0) & (plain[0][10] <= 0.0)
        if inside.any():
            switch = out[inside]
            per_barrier[:, switch] = plain[0][:, inside]
            packs[1][switch] = plain[1][inside]  # grad_h_bar
            packs[2][switch] = plain[2][inside]  # L_g h_bar
        return packs

    @staticmethod
    def split(packs: tuple):
        """The result of :meth:`__call__` from :meth:`packs`' arrays (row views)."""
        per_barrier, grad_bar, lg, per_agent, grad_v, per_agent_2 = packs
        h, h_bar, lf, push, norm, rhs, h_bar_hat, certified, s, margin, h_hat = per_barrier
        v, lf_v, push_v, norm_v, level, clf_rhs, v_hat, floor = per_agent
        lg_v, lg2, nu, damping = per_agent_2
        terms = BarrierTerms(h, h_bar, grad_bar, lf, lg, push, norm)
        clf = ClfTerms(v, grad_v, lf_v, lg_v, push_v, norm_v, lg2, nu, damping)
        return (terms, clf, rhs, h_bar_hat, certified, s, margin, h_hat, level, (clf_rhs, v_hat),
                floor)


@njit(cache=True)
def _rows_kernel(x, kind, agent_a, agent_b, poi, vp, tau_max, speed_bounds, edges, tables,
                 finite_bins, goals, scalars, full, sampled_data):
    """Every kernel of the stage; returns ``(per_barrier (11, K): h, h_bar, L_f h_bar, push,
    grad_norm, cbf_rhs, h_bar_hat, certified_margin, s, qp_margin, h_hat; grad_h_bar (K, 12);
    L_g h_bar (K, 4); per_agent (8, N): V, L_f V, push_v, |dV/dX|, reach level, the CLF row's
    right-hand side, V_hat and the surge input's floor (``shields.rows.speed_limit``); grad_v (N,
    6);
    per_agent_2 (4, N, 2): L_g V, lg2_V, drift_nu, damping_nu)``."""
    (d_s, radius, alpha, keep, decel, gamma, gain, sigma, eps, dt, reach_safety, bin_width, c1,
     c2, rho0_sq, goal_level, clf_alpha, g1, g2, lead, munk, common, view_local, reverse,
     reverse_gain) = (
        scalars[0], scalars[1], scalars[2], scalars[3], scalars[4], scalars[5], scalars[6],
        scalars[7], scalars[8], scalars[9], scalars[10], scalars[11], scalars[12], scalars[13],
        scalars[14], scalars[15], scalars[16], scalars[17], scalars[18], scalars[19],
        scalars[20], scalars[21] > 0.0, scalars[22], scalars[23], scalars[24])
    h, h_bar, grad_bar, lf, lg, push, norm = _barrier_terms_kernel(
        x, kind, agent_a, agent_b, poi, d_s, radius, alpha, keep, decel, munk, gamma, gain, sigma,
        vp, lead, common)
    h_hat, dist = _upper_bound_kernel(x, kind, agent_a, agent_b, poi, d_s, radius, alpha, keep,
                                      eps, lead)
    level = _reach_kernel(x, eps, dt, vp, tau_max, speed_bounds, reach_safety)
    last = edges.shape[0] - 1
    agent_cell = np.minimum(np.searchsorted(edges, level), last)  # clamped (certificate: <= 1)
    cell = np.maximum(agent_cell[agent_a], agent_cell[agent_b])
    rhs, h_bar_hat, certified, s, margin = row_margins(
        h_bar, lf, push, norm, kind, dist, cell, tables, finite_bins, bin_width, eps, dt, full,
        sampled_data)
    if view_local > 0.0 and decel > 0.0 and sampled_data:
        local_view_margins(x, kind, agent_a, poi, alpha, gamma, decel, munk, vp, tau_max, dt,
                           view_local, eps, rhs, margin, certified)
    v, grad_v = _clf_kernel(x, goals, c1, c2, rho0_sq)
    lf_v, lg_v, push_v, norm_v = _clf_lie(x, grad_v, vp, gamma)
    lg2, nu, damping = _clf_second_order(x, grad_v, goals, c1, c2, rho0_sq, vp)
    per_barrier = np.empty((11, h.shape[0]))
    for row, values in enumerate((h, h_bar, lf, push, norm, rhs, h_bar_hat, certified, s,
                                  margin, h_hat)):
        per_barrier[row] = values
    clf_rhs, v_hat = _clf_rows(v, lf_v, push_v, norm_v, goal_level, eps, clf_alpha, g1, g2)
    per_agent = np.empty((8, v.shape[0]))
    for row, values in enumerate((v, lf_v, push_v, norm_v, level, clf_rhs, v_hat)):
        per_agent[row] = values
    surge_floor(x, vp, tau_max[0], reverse, reverse_gain, per_agent[7])
    per_agent_2 = np.empty((4, v.shape[0], 2))
    for row, values in enumerate((lg_v, lg2, nu, damping)):
        per_agent_2[row] = values
    return per_barrier, grad_bar, lg, per_agent, grad_v, per_agent_2
