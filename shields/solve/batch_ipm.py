"""The interior point kernel of :mod:`shields.solve.batch_qp`: one block's dense primal-dual IPM
(Mehrotra predictor-corrector, infeasible start, bounds as their own slack pairs), its reduced
Newton system (variables private to one row eliminated row by row, :func:`_direction`), step
lengths, residuals and the Farkas certificate of infeasibility. Work buffers are rows of two
arrays indexed by the constants below (per variable and per row of the block)."""

from __future__ import annotations

import numpy as np
from numba import njit

#: The complementarity ``mu`` at which a block counts as solved (with the relative gap): a
#: degenerate variable (at a bound with a zero multiplier) ends ~sqrt(mu) inside the bound.
MU_TOL = 1e-12
#: Relative size of ``A' y`` and ``b' y`` in an infeasibility certificate (loose on purpose:
#: a block wrongly called infeasible only sends the QP to the elastic fallback, whose rows
#: that can hold keep no relaxation).
FARKAS = 1e-3

#: Rows of the per-variable (``v``) and per-row (``w``) work buffers.
P, C, LB, UB, Z, SL, ML, SU, MU, RD, RL, RU, DZ, DSL, DML, DSU, DMU, RCL, RCU, DIAG, IDIAG, \
    R, ISL, ISU, BEST = range(25)
N_VAR_BUFFERS = 25
H, S, LAM, RP, DS, DLAM, RC, IS, WR, IDEN, U = range(11)
N_ROW_BUFFERS = 11


@njit(cache=True, inline="always")
def _cholesky(n, a) -> bool:
    """In place, lower triangle; False on a non-positive pivot."""
    for j in range(n):
        d = a[j, j]
        for k in range(j):
            d -= a[j, k] * a[j, k]
        if not d > 0.0:
            return False
        d = np.sqrt(d)
        a[j, j] = d
        for i in range(j + 1, n):
            acc = a[i, j]
            for k in range(j):
                acc -= a[i, k] * a[j, k]
            a[i, j] = acc / d
    return True


@njit(cache=True, inline="always")
def _cho_solve(n, a, x):
    for i in range(n):
        acc = x[i]
        for k in range(i):
            acc -= a[i, k] * x[k]
        x[i] = acc / a[i, i]
    for i in range(n - 1, -1, -1):
        acc = x[i]
        for k in range(i + 1, n):
            acc -= a[k, i] * x[k]
        x[i] = acc / a[i, i]


@njit(cache=True, inline="always")
def _factor(n, m, ns, v, w, kkt, shared, private_row, shared_vars, has_l, has_u, g_val,
            g_col, g_ptr) -> bool:
    """The reduced normal matrix of the shared variables (:func:`_direction`):
    ``diag(D_S) + sum_rows W g_S g_S'`` with ``D = p + ml/sl + mu/su`` and each row's weight
    ``W = lam / (s + lam t)``, ``t = sum_private g^2 / D`` (its private variables eliminated),
    factorized in ``kkt``. False on a non-positive pivot."""
    for j in range(n):
        d = v[P, j]
        if has_l[j]:
            d += v[ML, j] * v[ISL, j]
        if has_u[j]:
            d += v[MU, j] * v[ISU, j]
        d = d * (1.0 + 1e-14) + 1e-14
        v[DIAG, j], v[IDIAG, j] = d, 1.0 / d
    for a in range(ns):
        for b in range(a + 1):
            kkt[a, b] = 0.0
        kkt[a, a] = v[DIAG, shared_vars[a]]
    for i in range(m):
        t = 0.0
        for k in range(g_ptr[i], g_ptr[i + 1]):
            if private_row[g_col[k]] >= 0:
                t += g_val[k] * g_val[k] * v[IDIAG, g_col[k]]
        den = w[S, i] + w[LAM, i] * t
        w[IDEN, i] = 1.0 / den
        weight = w[LAM, i] / den
        w[WR, i] = weight
        for k in range(g_ptr[i], g_ptr[i + 1]):
            a = shared[g_col[k]]
            if a < 0:
                continue
            wa = weight * g_val[k]
            for k2 in range(g_ptr[i], g_ptr[i + 1]):
                b = shared[g_col[k2]]
                if 0 <= b <= a:
                    kkt[a, b] += wa * g_val[k2]
    return _cholesky(ns, kkt)


@njit(cache=True, inline="always")
def _direction(n, m, ns, v, w, kkt, rhs, shared, private_row, shared_vars, has_l, has_u,
               g_val, g_col, g_ptr):
    """Newton direction for the complementarity targets ``w[RC]``, ``v[RCL]``, ``v[RCU]`` on
    the factorized matrix of :func:`_factor`; writes DZ, DS, DLAM, DSL, DML, DSU, DMU.

    With the bounds eliminated, ``D dz + G' dlam = r`` (``r = -r_d + Sl^-1 (r_cl - Ml r_l)
    - Su^-1 (r_cu - Mu r_u)``) and per row ``g . dz - (s / lam) dlam = -r_p - r_c / lam``.
    A private variable gives ``dz = (r - g dlam) / D``, so per row, with ``u = sum_private
    g r / D``: ``dlam = W (g_S . dz_S + u + r_p) + r_c / (s + lam t)``, and the shared
    variables solve ``(diag(D_S) + sum W g_S g_S') dz_S = r_S - sum g_S (W (u + r_p) + r_c /
    (s + lam t))``: no term grows as a slack or a multiplier goes to 0."""
    for j in range(n):
        value = -v[RD, j]
        if has_l[j]:
            value += (v[RCL, j] - v[ML, j] * v[RL, j]) * v[ISL, j]
        if has_u[j]:
            value -= (v[RCU, j] - v[MU, j] * v[RU, j]) * v[ISU, j]
        v[R, j] = value
    for a in range(ns):
        rhs[a] = v[R, shared_vars[a]]
    for i in range(m):
        u = 0.0
        for k in range(g_ptr[i], g_ptr[i + 1]):
            j = g_col[k]
            if private_row[j] >= 0:
                u += g_val[k] * v[R, j] * v[IDIAG, j]
        w[U, i] = u
        push = w[WR, i] * (u + w[RP, i]) + w[RC, i] * w[IDEN, i]
        for k in range(g_ptr[i], g_ptr[i + 1]):
            a = shared[g_col[k]]
            if a >= 0:
                rhs[a] -= push * g_val[k]
    _cho_solve(ns, kkt, rhs)
    for j in range(n):
        a = shared[j]
        v[DZ, j] = rhs[a] if a >= 0 else v[R, j] * v[IDIAG, j]  # isolated: r / D
    for i in range(m):
        acc = w[U, i] + w[RP, i]
        for k in range(g_ptr[i], g_ptr[i + 1]):
            j = g_col[k]
            if shared[j] >= 0:
                acc += g_val[k] * v[DZ, j]
        dlam = w[WR, i] * acc + w[RC, i] * w[IDEN, i]
        w[DLAM, i] = dlam
        for k in range(g_ptr[i], g_ptr[i + 1]):
            j = g_col[k]
            if private_row[j] >= 0:
                v[DZ, j] = (v[R, j] - g_val[k] * dlam) * v[IDIAG, j]
    for i in range(m):
        acc = 0.0
        for k in range(g_ptr[i], g_ptr[i + 1]):
            acc += g_val[k] * v[DZ, g_col[k]]
        w[DS, i] = -w[RP, i] - acc
    for j in range(n):
        if has_l[j]:
            step = v[DZ, j] + v[RL, j]
            v[DSL, j], v[DML, j] = step, (v[RCL, j] - v[ML, j] * step) * v[ISL, j]
        if has_u[j]:
            step = v[RU, j] - v[DZ, j]
            v[DSU, j], v[DMU, j] = step, (v[RCU, j] - v[MU, j] * step) * v[ISU, j]


@njit(cache=True, inline="always")
def _max_step(n, m, v, w, has_l, has_u) -> float:
    """Largest step in (0, 1] keeping every slack and multiplier non-negative."""
    alpha = 1.0
    for i in range(m):
        if w[DS, i] < 0.0:
            alpha = min(alpha, -w[S, i] / w[DS, i])
        if w[DLAM, i] < 0.0:
            alpha = min(alpha, -w[LAM, i] / w[DLAM, i])
    for j in range(n):
        if has_l[j]:
            if v[DSL, j] < 0.0:
                alpha = min(alpha, -v[SL, j] / v[DSL, j])
            if v[DML, j] < 0.0:
                alpha = min(alpha, -v[ML, j] / v[DML, j])
        if has_u[j]:
            if v[DSU, j] < 0.0:
                alpha = min(alpha, -v[SU, j] / v[DSU, j])
            if v[DMU, j] < 0.0:
                alpha = min(alpha, -v[MU, j] / v[DMU, j])
    return alpha


@njit(cache=True, inline="always")
def _complementarity_after(n, m, v, w, has_l, has_u, alpha) -> float:
    total = 0.0
    for i in range(m):
        total += (w[S, i] + alpha * w[DS, i]) * (w[LAM, i] + alpha * w[DLAM, i])
    for j in range(n):
        if has_l[j]:
            total += (v[SL, j] + alpha * v[DSL, j]) * (v[ML, j] + alpha * v[DML, j])
        if has_u[j]:
            total += (v[SU, j] + alpha * v[DSU, j]) * (v[MU, j] + alpha * v[DMU, j])
    return total


@njit(cache=True, inline="always")
def _residuals(n, m, v, w, has_l, has_u, g_val, g_col, g_ptr):
    """r_p, r_d, r_l, r_u and the inverses of the slacks; returns (largest primal residual,
    largest dual residual, its scale ``1 + max(|P z + q|, |A' y|)``, complementarity sum,
    primal objective)."""
    primal, gap = 0.0, 0.0
    for j in range(n):
        v[RD, j] = v[MU, j] - v[ML, j]
    for i in range(m):
        acc = 0.0
        for k in range(g_ptr[i], g_ptr[i + 1]):
            acc += g_val[k] * v[Z, g_col[k]]
            v[RD, g_col[k]] += g_val[k] * w[LAM, i]
        w[RP, i] = acc + w[S, i] - w[H, i]
        w[IS, i] = 1.0 / w[S, i]
        primal = max(primal, abs(w[RP, i]))
        gap += w[S, i] * w[LAM, i]
    dual, scale, objective = 0.0, 1.0, 0.0
    for j in range(n):
        grad = v[P, j] * v[Z, j] + v[C, j]
        scale = max(scale, 1.0 + abs(grad), 1.0 + abs(v[RD, j]))
        v[RD, j] += grad
        dual = max(dual, abs(v[RD, j]))
        objective += (0.5 * v[P, j] * v[Z, j] + v[C, j]) * v[Z, j]
        if has_l[j]:
            v[RL, j] = v[Z, j] - v[LB, j] - v[SL, j]
            v[ISL, j] = 1.0 / v[SL, j]
            primal = max(primal, abs(v[RL, j]))
            gap += v[SL, j] * v[ML, j]
        if has_u[j]:
            v[RU, j] = v[UB, j] - v[Z, j] - v[SU, j]
            v[ISU, j] = 1.0 / v[SU, j]
            primal = max(primal, abs(v[RU, j]))
            gap += v[SU, j] * v[MU, j]
    return primal, dual, scale, gap, objective


@njit(cache=True)
def _ipm(n, m, ns, v, w, kkt, rhs, shared, private_row, shared_vars, has_l, has_u, g_val,
         g_col, g_ptr, tol, accept, max_iter):
    """One block (module docstring). In: v[P], v[C], v[LB], v[UB], w[H]; out: v[Z]. Returns
    (status code, iterations)."""
    scale_p, n_bounds = 1.0, 0
    for j in range(n):  # start: the unconstrained minimizer clipped into the bounds
        has_l[j], has_u[j] = v[LB, j] > -1e20, v[UB, j] < 1e20
        value = -v[C, j] / v[P, j]
        v[ML, j], v[MU, j], v[SL, j], v[SU, j] = 0.0, 0.0, 1.0, 1.0
        if has_l[j]:
            value = max(value, v[LB, j])
            scale_p = max(scale_p, 1.0 + abs(v[LB, j]))
            n_bounds += 1
        if has_u[j]:
            value = min(value, v[UB, j])
            scale_p = max(scale_p, 1.0 + abs(v[UB, j]))
            n_bounds += 1
        v[Z, j] = value
        if has_l[j]:
            v[SL, j], v[ML, j] = max(value - v[LB, j], 1.0), 1.0
        if has_u[j]:
            v[SU, j], v[MU, j] = max(v[UB, j] - value, 1.0), 1.0
    for i in range(m):
        acc = 0.0
        for k in range(g_ptr[i], g_ptr[i + 1]):
            acc += g_val[k] * v[Z, g_col[k]]
        w[S, i], w[LAM, i] = max(w[H, i] - acc, 1.0), 1.0
        scale_p = max(scale_p, 1.0 + abs(w[H, i]))
    count = m + n_bounds
    if count == 0:  # unconstrained: the start is the minimizer
        return 0, 0
    best = np.inf
    for it in range(max_iter + 1):
        primal, dual, scale_d, gap, objective = _residuals(n, m, v, w, has_l, has_u, g_val,
                                                           g_col, g_ptr)
        if not np.isfinite(primal + dual + gap + objective):
            break
        error = max(primal / scale_p, dual / scale_d, gap / (1.0 + abs(objective)))
        if error <= tol and gap <= MU_TOL * count * scale_d:  # mu itself, too: a variable at
            return 0, it  # a weakly active bound sits ~sqrt(mu) inside it
        if error < best:  # kept: near the end, rounding in the normal equations can grow it
            best = error
            for j in range(n):
                v[BEST, j] = v[Z, j]
        elif error > 1e3 * best:  # diverging from the best iterate: stop there
            break
        if it == max_iter or _farkas(n, m, v, w, has_l, has_u):
            break
        if not _factor(n, m, ns, v, w, kkt, shared, private_row, shared_vars, has_l, has_u,
                       g_val, g_col, g_ptr):
            break
        for i in range(m):  # predictor: complementarity target 0
            w[RC, i] = -w[S, i] * w[LAM, i]
        for j in range(n):
            v[RCL, j], v[RCU, j] = -v[SL, j] * v[ML, j], -v[SU, j] * v[MU, j]
        _direction(n, m, ns, v, w, kkt, rhs, shared, private_row, shared_vars, has_l, has_u,
                   g_val, g_col, g_ptr)
        alpha = _max_step(n, m, v, w, has_l, has_u)
        mu = gap / count
        sigma = (_complementarity_after(n, m, v, w, has_l, has_u, alpha) / gap) ** 3
        for i in range(m):  # corrector: Mehrotra's second-order term, centring sigma mu
            w[RC, i] = -w[S, i] * w[LAM, i] - w[DS, i] * w[DLAM, i] + sigma * mu
        for j in range(n):
            if has_l[j]:
                v[RCL, j] = -v[SL, j] * v[ML, j] - v[DSL, j] * v[DML, j] + sigma * mu
            if has_u[j]:
                v[RCU, j] = -v[SU, j] * v[MU, j] - v[DSU, j] * v[DMU, j] + sigma * mu
        _direction(n, m, ns, v, w, kkt, rhs, shared, private_row, shared_vars, has_l, has_u,
                   g_val, g_col, g_ptr)
        alpha = min(1.0, 0.99 * _max_step(n, m, v, w, has_l, has_u))
        if alpha < 1e-12:  # stalled
            break
        for j in range(n):
            v[Z, j] += alpha * v[DZ, j]
            if has_l[j]:
                v[SL, j] += alpha * v[DSL, j]
                v[ML, j] += alpha * v[DML, j]
            if has_u[j]:
                v[SU, j] += alpha * v[DSU, j]
                v[MU, j] += alpha * v[DMU, j]
        for i in range(m):
            w[S, i] += alpha * w[DS, i]
            w[LAM, i] += alpha * w[DLAM, i]
    if _farkas(n, m, v, w, has_l, has_u):
        return 2, it
    for j in range(n):  # the best iterate
        v[Z, j] = v[BEST, j]
    if best <= accept:
        return 1, it
    return (3 if it == max_iter else 4), it


@njit(cache=True, inline="always")
def _farkas(n, m, v, w, has_l, has_u) -> bool:
    """The multipliers as a certificate of infeasibility of the rows and bounds ``A z <= b``:
    ``y = (lam, ml, mu) >= 0`` large, with ``|A' y| <= FARKAS |y|`` and ``b' y < -FARKAS |y|``
    (``A' y = G' lam - ml + mu = r_d - P z - q``, from the residuals just computed)."""
    size = 0.0
    for i in range(m):
        size = max(size, w[LAM, i])
    for j in range(n):
        size = max(size, v[ML, j], v[MU, j])
    if size < 1e3:
        return False
    worst, bty = 0.0, 0.0
    for i in range(m):
        bty += w[H, i] * w[LAM, i]
    for j in range(n):
        if has_l[j]:
            bty -= v[LB, j] * v[ML, j]
        if has_u[j]:
            bty += v[UB, j] * v[MU, j]
        worst = max(worst, abs(v[RD, j] - v[P, j] * v[Z, j] - v[C, j]))
    return worst <= FARKAS * size and bty < -FARKAS * size
