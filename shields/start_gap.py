"""The least start distance that puts a pair of vessels at rest inside the shield's robust pair
sets for every estimate the shield may see, for ``EnvConfig.start_gap``.

The random scenario spaces its starts by ``marine_env.scenarios.start_gap``: the env's own
``h_ij`` (centres ``d_s`` apart) at rest under ``gamma``, without the estimation error. The
shield's pair row is stricter: on the bow points (``pair_lead = l``, kept ``S = d_s + 2 l``
apart), and shifted by the estimation error at both levels (``shields.rows.rd2``,
``shields.rows.margins``). A start outside the row's set asks for a recovery that a vessel at
rest cannot make, and the elastic fallback relaxes it. The shield evaluates its row at the
estimate ``x_hat``, not at the true state, and ``x_hat`` is anywhere in the eps-ball of
``marine_env.disturbances.EstimationNoise``: ``|x_hat_i - x_i| <= eps`` over each vessel's
6-vector (position, heading and the three body speeds; Garg & Panagou, ACC 2021, bounded
measurement error). :func:`robust_start_gap` asks for the row's values ``h_hat`` and
``h_bar_hat`` to be <= 0 at every such estimate, and proves it with :func:`ball_bound`.

The bound (:func:`ball_bound`). With ``D = p_a - p_b + l (w_a - w_b)`` (``w = (cos psi,
sin psi)``), ``V_a = R(psi_a) (u_a, v_a + l r_a)`` and ``rho = |D|``, the pair row is

    h = S^2 - rho^2,   h_bar = -2 D . (V_a - V_b) + N(rho) + k h,
    N = 2 gamma sqrt(4 rho^2 + sigma^2)   (``gamma sigma`` for a uniform current),

and its gradient in vessel a's ``X_a = (p, psi, u, v, r)`` (b's alike, signs flipped) is

    dh_bar/dp_a = g = -2 (V_a - V_b) + c D,   c = N'(rho) / rho - 2 k,
    dh_bar/dpsi_a = l g . w_a^perp - 2 D . V_a^perp,
    dh_bar/dnu_a = -2 M' R(psi_a)' D,   M = [[1, 0, 0], [0, 1, l]],

so ``|dh_bar/dX_a|^2 = |g|^2 + (dh_bar/dpsi_a)^2 + 4 (rho^2 + l^2 y_a^2)``, ``y_a = D . w_a^perp``.
The true states are at rest, so the estimate's speeds are its errors. Let ``s_i``, ``t_i``
(``s_i^2 + t_i^2 <= eps^2``) be the norms of vessel i's pose and speed errors and ``b = sqrt(1 +
l^2)``. A bow point moves by at most ``|dp| + l |dpsi| <= b s_i``, so ``|rho_hat - rho| <= b (s_a +
s_b)``; ``|V_hat_i| <= b t_i`` (``M``'s norm); ``|y_hat_a| <= |y_a| + b (s_a + s_b) + rho s_a``
(the heading turns ``w^perp`` by at most ``s_a``) and ``<= rho_hat``. Write the relative speed
``V_a - V_b = -A e + P e^perp`` (``e = D / rho``, ``A`` the approach speed): ``-2 D . (V_a -
V_b) = 2 rho A``, ``|g|^2 = (c rho + 2 A)^2 + 4 P^2`` with ``A^2 + P^2 <= W^2``, ``W = b (t_a +
t_b)``, and the side speed ``|D . V_a^perp| / rho`` is at most ``b t_a`` and, with ``Z = W - A``
(the relative speed not spent on approach), ``sqrt(2 b t_a Z - Z^2)`` where ``b t_a > Z`` (vessel
b supplies at most ``b t_b`` of ``A``). ``(s_a + s_b, t_a + t_b)`` lies in the quarter disc of
radius ``2 eps`` (the sum of two of radius ``eps``); it is cut into :data:`ANGLE_PIECES` angular
pieces, on each of which the sums are bounded by the piece's corners (and each ``s_i, t_i`` by
``eps``), ``rho_hat``'s range into pieces of :data:`RHO_PIECE` m and ``A``'s into pieces of
:data:`SPEED_PIECE` m/s, both on grids fixed at multiples of their widths. On each piece every
term is bounded by the monotone parts it is made of (``N`` increasing, ``c rho = N' - 2 k rho``
a difference of increasing terms, ``c`` monotone, a square by its larger end), and ``h_bar``,
as a function of ``rho_hat`` concave where ``N'' <= 2 k``, by its left end where it falls
there. That bounds ``h_bar`` and ``|dh_bar/dX_a| + |dh_bar/dX_b|``, hence the ``paper``
margin's ``h_bar_hat = h_bar + eps |dh_bar/dX|`` (``shields.rows.margins``); with the ``full``
margin the shift is the tables' largest finite ``l_h_bar`` over the speed cells an estimate at
rest can fall in and the radius bins the ball can reach, and with the ``local`` margin the
smaller of the two bounds, the ``paper`` one plus ``H eps^2`` with ``H`` the tables' largest
curvature there. Where the QP
enforces only a share of the ``local`` margin (the automatic margin above ``eps = 0.25``),
the gap is still the whole bound's: a start inside the bound's set is inside the QP's, which is
larger, and the gap grows with ``eps``. ``h_hat = S^2 - (rho_hat - 2 b eps)^2``
(``marine_env.safety``) is largest at ``rho_hat = rho - 2 b eps``. The largest piece bound is
therefore an upper bound of the row's values over the whole 12-D ball (both vessels' 6-D
balls), not an estimate from samples; ``tests/test_start_gap.py`` holds it against an
adversarial search. Every piece's bound grows with ``eps`` (the angular pieces' corners scale
with it, the other grids are fixed and their pieces only widen), so for a fixed config the gap
does not decrease with ``eps``; the default config's ``barrier.pair_lead`` changes with ``eps``
(``shields.resolved``), and the gap with it.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numba import njit

import marine_env
from marine_env.safety import PAIR
from shields.config import ShieldConfig
from shields.filter import FilterModel, SafetyFilter
from shields.rows.lipschitz import reach_level
from shields.rows.stage import REACH_SAFETY

#: Angular pieces of the quarter disc of ``(s_a + s_b, t_a + t_b)`` (module docstring).
ANGLE_PIECES = 48
#: Width (m) of the pieces of the bow distance's range, on a grid fixed at multiples of it.
RHO_PIECE = 0.05
#: Width (m/s) of the pieces of the relative speed's approach component, on a fixed grid.
SPEED_PIECE = 0.1


def shield_core(gamma: float, eps: float, current: str = "adversarial",
                config: ShieldConfig | None = None) -> SafetyFilter:
    """The shield's filter core of a head-on pair under ``gamma``, ``eps`` and ``current``, in
    the centralized layout (it always holds the pair row as row 0; a decentralized one drops a
    pair its neighbour bound proves inactive). The pair row's values do not depend on the
    mode."""
    env = marine_env.parallel_env(n_agents=2, scenario="head_on", gamma=gamma, eps=eps,
                                  current=current if gamma > 0 else "none",
                                  noise="uniform" if eps > 0 else "none")
    env.reset(seed=0)
    return SafetyFilter(FilterModel.from_env(env),
                        replace(config or ShieldConfig(), mode="centralized"))


def pair_row_value(x_hat: np.ndarray, core: SafetyFilter) -> float:
    """``max(h_hat, h_bar_hat)`` of the pair row (row 0) at the estimate ``x_hat`` (2, 6)."""
    step = core.rows(x_hat)
    return float(max(step.h_hat[0], step.h_bar_hat[0]))


def rest_states(distance: float, psi_a: float, psi_b: float) -> np.ndarray:
    """Two vessels at rest ``distance`` apart on the x axis with headings ``psi_a``, ``psi_b``."""
    x = np.zeros((2, 6))
    x[1, 0] = distance
    x[:, 2] = psi_a, psi_b
    return x


def pair_values(distance: float, headings: np.ndarray, core: SafetyFilter) -> np.ndarray:
    """:func:`pair_row_value` at ``x_hat = x`` of two vessels at rest ``distance`` apart on the
    x axis, for each row of ``headings`` (H, 2)."""
    return np.array([pair_row_value(rest_states(distance, a, b), core) for a, b in headings])


def heading_grid(n_headings: int) -> np.ndarray:
    """Every pair of ``n_headings`` headings, plus the bows facing each other (H, 2)."""
    grid = np.linspace(-np.pi, np.pi, n_headings, endpoint=False)
    return np.array([(a, b) for a in grid for b in grid] + [(0.0, np.pi)])


def _rest_cells(core: SafetyFilter) -> int:
    """The number of speed cells an estimate of a vessel at rest can fall in: its speeds within
    ``eps`` of 0, its reach level (``shields.rows.lipschitz.reach_level``) at most the largest
    over the corners of that speed box (the drift's accelerations are largest there)."""
    eps, model = float(core.model.eps), core.model
    corners = np.zeros((8, 6))
    corners[:, 3:] = eps * np.array([[(k >> c) & 1 for c in range(3)] for k in range(8)]) * 2 - eps
    level = reach_level(corners, eps, model.dt, model.vessel, core.domain, REACH_SAFETY).max()
    return int(np.searchsorted(np.asarray(core.bounds.speed_edges), level)) + 1


def _table_max(core: SafetyFilter, table: int, lo: float, hi: float) -> float:
    """The pair row's largest finite constant of ``table`` (``LipschitzBounds.tables``: 0
    ``l_h_bar``, 3 ``h_bar``'s curvature) over the speed cells of a start at rest
    (:func:`_rest_cells`) and the radius bins of bow distances in ``[lo, hi]``, clamped as the
    rows stage clamps them (``shields.rows.margins.row_margins``; an inf constant leaves
    ``h_bar`` unshifted)."""
    tables, finite, width = core.bounds.tables, core.bounds.finite_bins, core.bounds.bin_width
    last = tables.shape[3] - 1
    best = 0.0
    for cell in range(min(_rest_cells(core), tables.shape[2])):
        first, final = finite[0, PAIR, cell], finite[1, PAIR, cell]
        b_lo = min(max(min(int(lo / width), last), first), final)
        b_hi = min(max(min(int(hi / width), last), first), final)
        values = tables[table, PAIR, cell, b_lo:b_hi + 1]
        values = values[np.isfinite(values)]
        if values.size:
            best = max(best, float(values.max()))
    return best


def ball_bound(distance: float, headings: np.ndarray, core: SafetyFilter) -> np.ndarray:
    """Per heading pair (H, 2) of two vessels at rest ``distance`` apart on the x axis, an upper
    bound of ``max(h_hat, h_bar_hat)`` of the shield's pair row over every estimate in the
    eps-ball of each vessel (module docstring: the bound and why it holds)."""
    r, spec, eps = core.resolved, core.spec, float(core.model.eps)
    lead = float(spec.pair_lead)
    psi_a, psi_b = headings[:, 0], headings[:, 1]
    dx = -distance + lead * (np.cos(psi_a) - np.cos(psi_b))  # D = p_a - p_b + l (w_a - w_b)
    dy = lead * (np.sin(psi_a) - np.sin(psi_b))
    rho = np.hypot(dx, dy)
    y_a = np.abs(-dx * np.sin(psi_a) + dy * np.cos(psi_a))  # |D . w_a^perp|
    y_b = np.abs(-dx * np.sin(psi_b) + dy * np.cos(psi_b))
    args = (rho, y_a, y_b, eps, lead, spec.safety_distance + 2.0 * lead, float(core.model.gamma),
            float(r.h_bar_gain), float(r.sigma), bool(spec.uniform_current))
    pieces = (ANGLE_PIECES, RHO_PIECE, SPEED_PIECE)
    paper = _bound_kernel(*args, False, 0.0, *pieces)
    if r.margin == "paper" or eps == 0.0:
        return paper
    reach = 2.0 * np.hypot(1.0, lead) * eps
    lo, hi = max(float(rho.min()) - reach, 0.0), float(rho.max()) + reach
    full = _bound_kernel(*args, True, eps * _table_max(core, 0, lo, hi), *pieces)
    if r.margin == "full":
        return full
    # local: min(l_h_bar eps, eps |dh_bar/dX| + H eps^2) (shields.rows.margins.row_margins)
    return np.minimum(full, paper + eps * eps * _table_max(core, 3, lo, hi))


@njit(cache=True)
def _bound_kernel(rho, y_a, y_b, eps, lead, span, gamma, k, sigma, uniform, full, shift,
                  n_theta, rho_piece, speed_piece):
    """:func:`ball_bound`'s pieces (module docstring), per heading pair: the largest piece
    bound of ``h_bar_hat``, and ``h_hat``'s bound."""
    beta = np.sqrt(1.0 + lead * lead)
    out = np.empty(rho.shape[0])
    for h in range(rho.shape[0]):
        best = span * span - max(rho[h] - 4.0 * beta * eps, 0.0) ** 2  # h_hat
        for j in range(n_theta):
            s_sum = 2.0 * eps * np.cos(0.5 * np.pi * j / n_theta)
            t_sum = 2.0 * eps * np.sin(0.5 * np.pi * (j + 1) / n_theta)
            s_one, t_one = min(s_sum, eps), min(t_sum, eps)
            w_rel, v_one = beta * t_sum, beta * t_one  # |V_a - V_b|, |V_i|
            rho_lo, rho_hi = max(rho[h] - beta * s_sum, 0.0), rho[h] + beta * s_sum
            ya = y_a[h] + beta * s_sum + rho[h] * s_one
            yb = y_b[h] + beta * s_sum + rho[h] * s_one
            m = np.floor(rho_lo / rho_piece)
            while m * rho_piece <= rho_hi:
                lo, hi = max(rho_lo, m * rho_piece), min(rho_hi, (m + 1.0) * rho_piece)
                m += 1.0
                if lo > hi:
                    continue
                n_lo, slope_lo, curve_lo = _push(lo, gamma, sigma, uniform)
                n_hi, slope_hi, _ = _push(hi, gamma, sigma, uniform)
                c_lo, c_hi = slope_lo - 2.0 * k * hi, slope_hi - 2.0 * k * lo  # c rho_hat
                c_abs = max(abs(_c_of(lo, gamma, sigma, k, uniform)),
                            abs(_c_of(hi, gamma, sigma, k, uniform)))
                yh_a, yh_b = min(hi, ya), min(hi, yb)
                i = np.floor(-w_rel / speed_piece)
                while i * speed_piece <= w_rel:
                    a_lo = max(-w_rel, i * speed_piece)
                    a_hi = min(w_rel, (i + 1.0) * speed_piece)
                    i += 1.0
                    if a_lo > a_hi:
                        continue
                    # h_bar <= f(rho_hat) = 2 rho_hat A + N + k (S^2 - rho_hat^2), A <= a_hi
                    if curve_lo <= 2.0 * k and 2.0 * a_hi + slope_lo - 2.0 * k * lo <= 0.0:
                        h_bar = 2.0 * lo * a_hi + n_lo + k * (span * span - lo * lo)
                    else:  # f concave and falling on the piece: its left end; else term-wise
                        h_bar = 2.0 * max(lo * a_hi, hi * a_hi) + n_hi + k * (span * span
                                                                              - lo * lo)
                    if full:
                        best = max(best, h_bar + shift)
                        continue
                    along = max((c_lo + 2.0 * a_lo) ** 2, (c_hi + 2.0 * a_hi) ** 2)
                    a_min = 0.0 if a_lo <= 0.0 <= a_hi else min(a_lo * a_lo, a_hi * a_hi)
                    g2 = along + 4.0 * max(w_rel * w_rel - a_min, 0.0)  # >= |dh_bar/dp|^2
                    g = np.sqrt(g2)
                    slack = w_rel - a_lo  # the relative speed not spent on approach
                    side = v_one if v_one <= slack else np.sqrt(max(2.0 * v_one * slack
                                                                    - slack * slack, 0.0))
                    norm = 0.0
                    for y in (yh_a, yh_b):
                        turn = lead * min(g, 2.0 * w_rel + c_abs * y) + 2.0 * hi * side
                        norm += np.sqrt(g2 + turn * turn + 4.0 * (hi * hi + lead * lead * y * y))
                    best = max(best, h_bar + eps * norm)
        out[h] = best
    return out


@njit(cache=True)
def _push(x, gamma, sigma, uniform):
    """``N``, ``N'`` and ``N''`` at bow distance ``x`` (the current's term of ``h_bar``)."""
    if uniform:
        return gamma * sigma, 0.0, 0.0
    q = 4.0 * x * x + sigma * sigma
    root = np.sqrt(q)
    return 2.0 * gamma * root, 8.0 * gamma * x / root, 8.0 * gamma * sigma * sigma / (q * root)


@njit(cache=True)
def _c_of(x, gamma, sigma, k, uniform):
    """``c = N'(rho) / rho - 2 k`` at ``rho = x``."""
    if uniform:
        return -2.0 * k
    return 8.0 * gamma / np.sqrt(4.0 * x * x + sigma * sigma) - 2.0 * k


def robust_start_gap(gamma: float, eps: float, current: str = "adversarial",
                     config: ShieldConfig | None = None, n_headings: int = 12,
                     tol: float = 1e-3) -> float:
    """A distance (m) at which two vessels at rest in any of ``n_headings`` x ``n_headings``
    headings (plus the bows facing each other) start inside the robust pair sets of a shield
    with ``config`` (default: ``ShieldConfig()``, its eps-dependent defaults resolved for
    ``eps``) under ``gamma``, ``eps`` and the ``current`` model (a uniform one, ``constant`` or
    ``time_varying``, drifts both vessels alike and adds only ``gamma sigma`` to the pair rows;
    the others count each vessel's current apart), for every estimate the shield may see: the
    pair row's ``h_hat`` and ``h_bar_hat`` are <= 0 at every ``x_hat`` within ``eps`` of the
    true states over each vessel's 6-vector (:func:`ball_bound`, an upper bound over the ball,
    not a sample). Found by bisection to ``tol``, kept on the side where the bound holds: the
    returned distance satisfies it, and within ``tol`` below it the bound was positive. The bound,
    not the row, is what the bisection sees: the least distance of the row itself over the
    ball is below it (by about 0.15 m at gamma 0.5, eps 0.2 and 0.5, by an adversarial
    search)."""
    core = shield_core(gamma, eps, current, config)
    headings = heading_grid(n_headings)
    low, high = 0.5, 40.0
    if ball_bound(high, headings, core).max() > 0.0:
        raise ValueError(f"robust_start_gap: no gap up to {high} m at gamma={gamma}, eps={eps}")
    while high - low > tol:
        mid = 0.5 * (low + high)
        low, high = (mid, high) if ball_bound(mid, headings, core).max() > 0.0 else (low, mid)
    return high
