"""The filter's rows stage in one compiled call: barrier terms (``shields.rows.rd2``), the
barriers' upper bounds over the eps-ball (``marine_env.safety``), the reach level and speed cells
(``shields.rows.lipschitz``), the margins (``shields.rows.margins``), the surge floor
(``shields.rows.speed_limit``) and the goal CLF's terms and rows (``shields.rows.clf``, eq. C2).

The kernels are those of the modules named, called unchanged from one ``njit`` function: at
small N the stage's compiled work is a few microseconds, less than each kernel's call from
Python would cost (dispatch, boxing). :class:`RowsStage` is built once per layout and
calibration; a call allocates the step's packed arrays, the kernel writes into them (an array
returned from compiled code costs about 0.3 us of boxing each, one passed in a tenth of that) and
the step's :class:`StepRows` gives named views of them.
``tests/test_rows_stage.py`` checks the stage against the kernels called one by one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from marine_env.physics import pack_vessel
from marine_env.safety import BarrierLayout, SafetySpec, _clf_kernel, _upper_bound_kernel
from shields.rows.clf import _clf_rows, _sampled, sampled_constants
from shields.rows.lipschitz import LipschitzBounds, SafetyDomain, _reach_kernel
from shields.rows.margins import MARGIN_CODES, local_view_margins, row_margins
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

#: The rows of :func:`_rows_kernel`'s packed arrays, by name.
PER_BARRIER = ("h", "h_bar", "lf_h_bar", "push_h_bar", "grad_norm", "cbf_rhs", "h_bar_hat",
               "certified_margin", "s", "qp_margin", "h_hat", "paper_margin", "paper_h_bar_hat")
PER_AGENT = ("v", "lf_v", "push_v", "norm_v", "level", "clf_rhs", "v_hat", "surge_floor")
PER_AGENT_2 = ("lg_v", "lg2_v", "drift_nu", "damping_nu")


@dataclass(slots=True)
class Rows:
    """The terms of every row at ``x_hat`` as the QP takes them, in physical units
    (``shields.solve.qp.assemble``): what :class:`RowsStage` gives as ``StepRows.qp``, or a
    strategy's own (``shields.strategies``)."""

    clf_lg: np.ndarray  # (N, 2) L_g V (the sampled row: its linear coefficient)
    clf_rhs: np.ndarray  # (N,) -L_f V - gamma|dV/dp| - alpha_1 max(0,V_hat)^g1 - ...
    v_hat: np.ndarray  # (N,)
    cbf_lg: np.ndarray  # (K, 4) L_g h_bar
    cbf_rhs: np.ndarray  # (K,) -L_f h_bar - gamma|dh_bar/dp| - margin
    h_bar_hat: np.ndarray  # (K,)
    clf_curvature: np.ndarray | None = None  # (N, 2) sampled CLF row (shields.rows.clf)
    clf_points: np.ndarray | None = None  # (N, 2, C) its tangent points
    surge_floor: np.ndarray | None = None  # (N,) least a_u (shields.rows.speed_limit); None: -1


class StepRows:
    """Every row term of one step at ``x_hat`` (K barriers, N agents): the packed arrays of
    :func:`_rows_kernel` and the goal rows, with each quantity a named view.

    Per barrier (K,): ``h``, ``h_bar``, ``lf_h_bar``, ``push_h_bar`` (the current's worst case),
    ``grad_norm``, ``cbf_rhs`` (the QP row's right-hand side with its margins), ``h_bar_hat``
    (``h_bar`` shifted by its estimation margin), ``certified_margin``, ``s``
    (``shields.certificate``), ``qp_margin`` (the margins in ``cbf_rhs``), ``h_hat`` (the
    largest ``h`` over the eps-ball), ``paper_margin`` and ``paper_h_bar_hat`` (the ``paper``
    margin's, which the elastic fallback gives way to first); ``grad_h_bar`` (K, 12),
    ``lg_h_bar`` (K, 4). Per agent (N,): ``v``, ``lf_v``, ``push_v``, ``norm_v``, ``level``
    (the reach level, <= 1: every state the step can reach is in the domain), ``clf_rhs`` and
    ``v_hat`` (the paper's CLF row, C2),
    ``surge_floor`` (the least normalized surge input, ``shields.rows.speed_limit``); ``grad_v``
    (N, 6); (N, 2): ``lg_v``, ``lg2_v``, ``drift_nu``, ``damping_nu``. ``qp``: the rows the QP
    takes (:class:`Rows`: the barrier rows, and the CLF rows of the paper or, where configured,
    the sampled row, ``shields.rows.clf``).
    """

    __slots__ = ("per_barrier", "grad_h_bar", "lg_h_bar", "per_agent", "grad_v", "per_agent_2",
                 "qp")

    def __init__(self, packs: tuple, qp: Rows) -> None:
        (self.per_barrier, self.grad_h_bar, self.lg_h_bar, self.per_agent, self.grad_v,
         self.per_agent_2) = packs
        self.qp = qp

    @property
    def in_domain(self) -> np.ndarray:
        """(N,) every state the agent can reach within the step lies in the declared domain."""
        return self.per_agent[4] <= 1.0

    @property
    def terms(self) -> BarrierTerms:
        """The barrier terms (``shields.rows.rd2.BarrierTerms``)."""
        b = self.per_barrier
        return BarrierTerms(b[0], b[1], self.grad_h_bar, b[2], self.lg_h_bar, b[3], b[4])

    @property
    def clf(self) -> ClfTerms:
        """The goal CLF's terms (``shields.rows.rd2.ClfTerms``)."""
        a, a2 = self.per_agent, self.per_agent_2
        return ClfTerms(a[0], self.grad_v, a[1], a2[0], a[2], a[3], a2[1], a2[2], a2[3])


def _view(array: str, row: int, name: str) -> property:
    return property(lambda self: getattr(self, array)[row], doc=f"``{name}`` (class docstring)")


for _array, _names in (("per_barrier", PER_BARRIER), ("per_agent", PER_AGENT),
                       ("per_agent_2", PER_AGENT_2)):
    for _row, _name in enumerate(_names):
        setattr(StepRows, _name, _view(_array, _row, _name))


class RowsStage:
    """The packed inputs of one model and layout (cached by the filter), called per step.

    ``clf_constants``: ``(goal_level, alpha, gamma_1, gamma_2)`` of the CLF row (eq. C2);
    ``sampled``: ``(horizon, tau_max, input_gain, n_grid)`` of the sampled CLF row
    (``shields.rows.clf``), None for the paper's; ``margin`` (``ShieldConfig.margin``) and
    ``margin_share`` (how much of the ``local`` margins the QP enforces,
    ``shields.rows.margins.row_margins``); ``view_local > 0``: the braking view rows' QP
    and certified margins are their largest change over the box the true state can hold within
    the step (``shields.rows.margins.view_step_change``, accelerations times ``view_local``)
    where that is below the tables'; ``reverse``: ``(u_rev, k)`` of the reverse-speed limit
    (``shields.rows.speed_limit``; ``u_rev = 0``: off).
    """

    def __init__(self, spec: SafetySpec, layout: BarrierLayout, vessel, *, gamma: float,
                 gain: float, sigma: float, eps: float, dt: float, domain: SafetyDomain,
                 bounds: LipschitzBounds, margin: str, sampled_data: bool,
                 margin_share: float = 1.0,
                 clf_constants: tuple[float, float, float, float],
                 sampled: tuple | None = None, view_local: float = 0.0,
                 reverse: tuple[float, float] = (0.0, 0.0)) -> None:
        self.layout, self.bounds = layout, bounds
        self.shape = (layout.n_barriers, layout.n_agents)  # (K, N)
        scalars = np.array([  # one array: each argument of a compiled call costs its dispatch
            spec.safety_distance, spec.fov_radius, spec.fov_half_angle, spec.keep_off,
            spec.view_decel, gamma, gain, sigma, eps, dt, REACH_SAFETY, bounds.bin_width,
            spec.c1, spec.c2, float(spec.goal_blend_radius) ** 2, *clf_constants,
            spec.pair_lead, spec.view_munk, float(spec.uniform_current), view_local, *reverse,
            margin_share],
            dtype=np.float64)
        self.args = (
            layout.kind, layout.agent_a, layout.agent_b, np.ascontiguousarray(spec.poi),
            pack_vessel(vessel), np.asarray(vessel.tau_max, dtype=np.float64),
            domain.speed_bounds, np.asarray(bounds.speed_edges, dtype=np.float64),
            bounds.tables, bounds.finite_bins, np.ascontiguousarray(spec.goals, dtype=np.float64),
            scalars, MARGIN_CODES[margin], bool(sampled_data))
        self.sampled = None if sampled is None else sampled_constants(*sampled)

    def __call__(self, x_hat: np.ndarray) -> StepRows:
        """The step's rows at ``x_hat``: one compiled call writing the step's packed arrays,
        then the sampled CLF row where configured."""
        k, n = self.shape
        packs = (np.empty((13, k)), np.empty((k, 12)), np.empty((k, 4)), np.empty((8, n)),
                 np.empty((n, 6)), np.empty((4, n, 2)))
        _rows_kernel(np.ascontiguousarray(x_hat, dtype=np.float64), *self.args, *packs)
        per_barrier, lg_h_bar, per_agent, per_agent_2 = packs[0], packs[2], packs[3], packs[5]
        if self.sampled is None:
            qp = Rows(per_agent_2[0], per_agent[5], per_agent[6], lg_h_bar, per_barrier[5],
                      per_barrier[6], None, None, per_agent[7])
        else:
            lg, rhs, curvature, points = _sampled(per_agent_2[0], per_agent_2[1], per_agent_2[2],
                                                  per_agent_2[3], per_agent[5], *self.sampled)
            qp = Rows(lg, rhs, per_agent[6], lg_h_bar, per_barrier[5], per_barrier[6],
                      curvature, points, per_agent[7])
        return StepRows(packs, qp)


@njit(cache=True)
def _rows_kernel(x, kind, agent_a, agent_b, poi, vp, tau_max, speed_bounds, edges, tables,
                 finite_bins, goals, scalars, margin, sampled_data, per_barrier, grad_h_bar,
                 lg_h_bar, per_agent, grad_v_out, per_agent_2):
    """Every kernel of the stage, written into the packed arrays: ``per_barrier`` (13, K): h,
    h_bar, L_f h_bar, push, grad_norm, cbf_rhs, h_bar_hat, certified_margin, s, qp_margin, h_hat,
    paper_margin, paper_h_bar_hat;
    ``grad_h_bar`` (K, 12); ``lg_h_bar`` (K, 4); ``per_agent`` (8, N): V, L_f V, push_v, |dV/dX|,
    reach level, the CLF row's right-hand side, V_hat and the surge input's floor
    (``shields.rows.speed_limit``); ``grad_v_out`` (N, 6); ``per_agent_2`` (4, N, 2): L_g V,
    lg2_V, drift_nu, damping_nu."""
    (d_s, radius, alpha, keep, decel, gamma, gain, sigma, eps, dt, reach_safety, bin_width, c1,
     c2, rho0_sq, goal_level, clf_alpha, g1, g2, lead, munk, common, view_local, reverse,
     reverse_gain, share) = (
        scalars[0], scalars[1], scalars[2], scalars[3], scalars[4], scalars[5], scalars[6],
        scalars[7], scalars[8], scalars[9], scalars[10], scalars[11], scalars[12], scalars[13],
        scalars[14], scalars[15], scalars[16], scalars[17], scalars[18], scalars[19],
        scalars[20], scalars[21] > 0.0, scalars[22], scalars[23], scalars[24], scalars[25])
    h, h_bar, grad_bar, lf, lg, push, norm = _barrier_terms_kernel(
        x, kind, agent_a, agent_b, poi, d_s, radius, alpha, keep, decel, munk, gamma, gain, sigma,
        vp, lead, common)
    h_hat, dist = _upper_bound_kernel(x, kind, agent_a, agent_b, poi, d_s, radius, alpha, keep,
                                      eps, lead)
    level = _reach_kernel(x, eps, dt, vp, tau_max, speed_bounds, reach_safety)
    last = edges.shape[0] - 1
    agent_cell = np.minimum(np.searchsorted(edges, level), last)  # clamped (certificate: <= 1)
    cell = np.maximum(agent_cell[agent_a], agent_cell[agent_b])
    rhs, h_bar_hat, certified, s, qp_margin, paper_margin, paper_hat = row_margins(
        h_bar, lf, push, norm, kind, dist, cell, tables, finite_bins, bin_width, eps, dt, margin,
        share, sampled_data)
    if view_local > 0.0 and decel > 0.0 and sampled_data:
        local_view_margins(x, kind, agent_a, poi, alpha, gamma, decel, munk, vp, tau_max, dt,
                           view_local, eps, rhs, qp_margin, certified, paper_margin)
    v, grad_v = _clf_kernel(x, goals, c1, c2, rho0_sq)
    lf_v, lg_v, push_v, norm_v = _clf_lie(x, grad_v, vp, gamma)
    lg2, nu, damping = _clf_second_order(x, grad_v, goals, c1, c2, rho0_sq, vp)
    grad_h_bar[:] = grad_bar
    lg_h_bar[:] = lg
    grad_v_out[:] = grad_v
    for row, values in enumerate((h, h_bar, lf, push, norm, rhs, h_bar_hat, certified, s,
                                  qp_margin, h_hat, paper_margin, paper_hat)):
        per_barrier[row] = values
    clf_rhs, v_hat = _clf_rows(v, lf_v, push_v, norm_v, goal_level, eps, clf_alpha, g1, g2)
    for row, values in enumerate((v, lf_v, push_v, norm_v, level, clf_rhs, v_hat)):
        per_agent[row] = values
    surge_floor(x, vp, tau_max[0], reverse, reverse_gain, per_agent[7])
    for row, values in enumerate((lg_v, lg2, nu, damping)):
        per_agent_2[row] = values
