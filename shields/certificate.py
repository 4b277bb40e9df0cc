"""The per-step, per-barrier certificate of the shield.

Guarantee behind ``certified`` (per step, per agent): the solve gave an answer (the plain QP's or
the elastic fallback's: the certificate checks the applied action itself, so a relaxed row fails
it unless the action meets the full row anyway; braking is never certified), and
for every barrier of the agent, with ``s = h_bar(x_hat) + l_h_bar eps``:

1. every true state the step can reach (the eps-ball of ``x_hat``, moved by the largest
   accelerations over ``dt``: ``shields.rows.lipschitz.reach_level <= 1``) lies in the declared
   domain, the eps-ball lies in ``{h <= 0}`` (``barrier_upper_bound <= 0``) and ``s <= 0``;
2. the applied action meets the full robust row
   ``L_f h_bar + L_g h_bar tau + gamma |dh_bar/dp| + l_row eps + 1/2 M dt <= -delta s``
   at ``x_hat`` with ``0 <= delta <= 1/dt`` (``l_row`` bounds the row's change over the eps-ball,
   ``M`` its rate of change along the motion; ``shields.rows.lipschitz``).

Then for every current ``|w| <= gamma`` and every true state within ``eps`` of ``x_hat``, the true
``h_bar`` stays ``<= s (1 - delta t) <= 0`` over the held step, so ``h_dot <= -k h`` and the true
``h`` stays ``<= 0`` at every instant of the step (``shields.rows.lipschitz`` for the constants). An
uncertified step may still be safe; it carries no guarantee.

:func:`certify` is the pipeline's stage after the solve: the applied action (the QP's clipped
into the box), the elastic amounts that count as relaxed rows, the certificate above and the
reversal flags of the applied input (the chatter metric of ``agents.metrics``), in one compiled
call.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from marine_env.safety import BarrierLayout
from shields.fallback import RELAXED_TOL
from shields.rows.stage import StepRows

#: An input channel *reverses* when it changes sign by more than this (half the normalized
#: box ``[-1, 1]``): the chatter metric of ``agents.metrics``.
REVERSAL_JUMP = 1.0
_NO_ACTION = np.empty((0, 2))  # the previous action's place when there is none
_NO_FLAGS = np.empty(0, dtype=np.bool_)  # no reversal flags to write


class Certified(NamedTuple):
    """What :func:`certify` gives for one step."""

    applied: np.ndarray  # (N, 2) normalized, in the box
    elastic: np.ndarray  # (rows,) elastic amounts, solver noise below RELAXED_TOL as 0
    certified: np.ndarray  # (K,) bool: the certificate of each barrier (module docstring)
    reversal: np.ndarray | None  # (N,) bool against the previous applied action; None: none


def certify(actions: np.ndarray, elastic: np.ndarray, dk: np.ndarray, rows: StepRows,
            layout: BarrierLayout, tau_max: np.ndarray, dt: float,
            previous: np.ndarray | None = None) -> Certified:
    """The applied action of the QP's ``actions`` (N, 2) with the slack gains ``dk`` (K,) and
    the ``elastic`` amounts, certified on the step's ``rows`` (module docstring); the reversal
    flags against the ``previous`` step's applied action where given. The compiled call writes
    into arrays allocated here (cheaper than arrays returned from compiled code)."""
    n, k = actions.shape[0], dk.shape[0]
    out = Certified(np.empty((n, 2)), np.empty(elastic.shape[0]), np.empty(k, dtype=np.bool_),
                    None if previous is None else np.empty(n, dtype=np.bool_))
    _certify(actions, elastic, RELAXED_TOL, rows.per_barrier, rows.lg_h_bar, dk, tau_max,
             rows.per_agent, layout.agent_a, layout.agent_b, layout.has_b, dt,
             _NO_ACTION if previous is None else np.asarray(previous, dtype=np.float64),
             REVERSAL_JUMP, out.applied, out.elastic, out.certified,
             _NO_FLAGS if previous is None else out.reversal)
    return out


@njit(cache=True)
def _certify(actions, elastic, relaxed_tol, per_barrier, lg, dk, tau_max, per_agent, agent_a,
             agent_b, has_b, dt, previous, jump, applied, relaxed, certified, flips):
    """:func:`clip_and_certify` on the rows stage's packed arrays (``shields.rows.stage``:
    ``per_barrier`` rows 2, 3, 7, 8, 10 ``L_f h_bar``, the current's push, the certified
    margin, ``s``, ``h_hat``; ``per_agent`` row 4 the reach level, in the domain where
    ``<= 1``) into ``applied``, ``relaxed`` and ``certified`` and, where ``flips`` is not empty,
    :func:`_reversal` against ``previous`` into it."""
    clip_and_certify(actions, elastic, relaxed_tol, per_barrier[2], lg, per_barrier[3],
                     per_barrier[7], per_barrier[8], per_barrier[10], dk, tau_max,
                     per_agent[4] <= 1.0, agent_a, agent_b, has_b, dt, applied, relaxed,
                     certified)
    if flips.shape[0] > 0:
        flips[:] = _reversal(previous, applied, jump)


def reversal(previous: np.ndarray, applied: np.ndarray) -> np.ndarray:
    """(N,) bool: ``agents.metrics.reversal_flags`` of two applied actions, compiled."""
    return _reversal(np.asarray(previous, dtype=np.float64),
                     np.asarray(applied, dtype=np.float64), REVERSAL_JUMP)


@njit(cache=True)
def _reversal(previous, applied, jump):
    """``agents.metrics.reversal_flags``: an agent reverses when a channel changes sign
    (``previous * applied < 0``) by more than ``jump``."""
    if previous.shape != applied.shape:
        raise ValueError("reversal: the previous and the applied action differ in shape")
    out = np.zeros(applied.shape[0], dtype=np.bool_)
    for i in range(applied.shape[0]):
        for c in range(applied.shape[1]):
            if previous[i, c] * applied[i, c] < 0.0 and abs(applied[i, c] - previous[i, c]) > jump:
                out[i] = True
    return out


@njit(cache=True)
def certificate(lf, lg, push, certified_margin, s, h_hat, dk, tau, in_domain, agent_a, agent_b,
                has_b, dt, out):
    """The per-barrier certificate of the module docstring, for the applied ``tau``, into
    ``out`` (K,) bool; ``in_domain`` (N,): every state the agent can reach within the step lies
    in D."""
    for m in range(lf.shape[0]):
        a, b = agent_a[m], agent_b[m]
        row = lf[m] + push[m] + certified_margin[m] + lg[m, 0] * tau[a, 0] + lg[m, 1] * tau[a, 1]
        if has_b[m]:
            row += lg[m, 2] * tau[b, 0] + lg[m, 3] * tau[b, 1]
        tol = 1e-6 * (1.0 + abs(row))
        out[m] = (h_hat[m] <= 0.0 and s[m] <= 0.0 and dk[m] >= 0.0 and dk[m] * dt <= 1.0
                  and row <= -dk[m] * s[m] + tol and in_domain[a] and in_domain[b])


@njit(cache=True)
def clip_and_certify(actions, elastic, relaxed_tol, lf, lg, push, certified_margin, s, h_hat,
                     dk, tau_max, in_domain, agent_a, agent_b, has_b, dt, applied, relaxed,
                     certified):
    """Into ``applied`` the applied action (the QP's ``actions`` clipped into the box), into
    ``relaxed`` the elastic amounts (those below ``relaxed_tol`` are solver noise: 0) and into
    ``certified`` :func:`certificate` of the applied ``tau``, in one compiled pass."""
    n = actions.shape[0]
    tau = np.empty((n, 2))
    for i in range(n):
        for c in range(2):
            applied[i, c] = min(max(actions[i, c], -1.0), 1.0)
            tau[i, c] = applied[i, c] * tau_max[c]
    for r in range(elastic.shape[0]):
        relaxed[r] = elastic[r] if elastic[r] > relaxed_tol else 0.0
    certificate(lf, lg, push, certified_margin, s, h_hat, dk, tau, in_domain, agent_a, agent_b,
                has_b, dt, certified)
