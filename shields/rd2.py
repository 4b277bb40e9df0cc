"""Robust relative-degree-2 barriers and the goal CLF: values and Lie derivatives at ``x_hat``.

For a barrier ``h(q)`` of one or two agents' configurations (``marine_env.safety``), the first level
(paper eq. ``h_rel_deg_2``, generalized with a gain ``k`` and made robust to the current) is

    h_bar = L_f h + gamma * sum_a sqrt(|dh/dp_a|^2 + sigma^2) + k h,

so ``h_bar <= 0`` gives ``h_dot <= -k h`` for every current ``|w| <= gamma`` (the smoothing ``sigma``
only enlarges the term and keeps ``h_bar`` C^1 where ``dh/dp`` vanishes). The second level is the
robust CBF condition on ``h_bar`` (paper eq. C3/C4), whose disturbance term
``gamma * sum_a |dh_bar/dp_a|`` is computed here. Everything is analytic: gradients and Hessians of
``h`` in ``q`` come from ``marine_env.safety``; tests compare every derivative with finite
differences.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from marine_env.safety import (
    BarrierLayout,
    SafetySpec,
    barrier_geometry,
    clf_geometry,
    kinematic_rates,
)
from marine_env.vessel import VesselParams, drift


@dataclass(frozen=True)
class BarrierTerms:
    """Per-barrier quantities at one state (K barriers, slots a and b of 6 states each)."""

    h: np.ndarray  # (K,)
    h_bar: np.ndarray  # (K,)
    grad_h_bar: np.ndarray  # (K, 12): d h_bar / d(X_a, X_b)
    lf_h_bar: np.ndarray  # (K,)
    lg_h_bar: np.ndarray  # (K, 4): coefficients of (tau_u_a, tau_r_a, tau_u_b, tau_r_b)
    push_h_bar: np.ndarray  # (K,): gamma * sum_a |d h_bar / d p_a|, the current's worst case


@dataclass(frozen=True)
class ClfTerms:
    """Goal CLF per agent (paper's V with state-dependent X_d)."""

    v: np.ndarray  # (N,)
    grad_v: np.ndarray  # (N, 6)
    lf_v: np.ndarray  # (N,)
    lg_v: np.ndarray  # (N, 2)
    push_v: np.ndarray  # (N,): gamma * |dV/dp|


def _norms(vectors: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("...d,...d->...", vectors, vectors))


def barrier_terms(states: np.ndarray, spec: SafetySpec, layout: BarrierLayout,
                  vessel: VesselParams, gamma: float, gain: float, sigma: float) -> BarrierTerms:
    """``h``, ``h_bar`` and the Lie derivatives of ``h_bar`` for every barrier at ``states``."""
    h, grad, hess = barrier_geometry(states, spec, layout)
    qdot = kinematic_rates(states, layout)  # (K, 6)
    mask_b = layout.has_b.astype(float)
    a, b = layout.agent_a, layout.agent_b
    psi_a, psi_b = states[a, 2], states[b, 2]

    # L_f h = dh/dq . q_dot0 and its gradient in (q, nu)
    lf_h = np.einsum("kq,kq->k", grad, qdot)
    d_q = np.einsum("kqr,kr->kq", hess, qdot)
    # q_dot0 depends on psi through the rotation: d(p_dot)/d psi = (-y_dot, x_dot)
    d_q[:, 2] += grad[:, 0] * -qdot[:, 1] + grad[:, 1] * qdot[:, 0]
    d_q[:, 5] += grad[:, 3] * -qdot[:, 4] + grad[:, 4] * qdot[:, 3]
    d_nu = np.empty((len(h), 6))
    for slot, psi in ((0, psi_a), (3, psi_b)):
        gp = grad[:, slot:slot + 2]
        c, s = np.cos(psi), np.sin(psi)
        d_nu[:, slot] = gp[:, 0] * c + gp[:, 1] * s  # d/du
        d_nu[:, slot + 1] = -gp[:, 0] * s + gp[:, 1] * c  # d/dv
        d_nu[:, slot + 2] = grad[:, slot + 2]  # d/dr

    # robust first-level term gamma * sqrt(|dh/dp|^2 + sigma^2) per slot
    norm_a = np.sqrt(np.einsum("kd,kd->k", grad[:, 0:2], grad[:, 0:2]) + sigma**2)
    norm_b = np.sqrt(np.einsum("kd,kd->k", grad[:, 3:5], grad[:, 3:5]) + sigma**2)
    d_q += gamma * (np.einsum("kqd,kd->kq", hess[:, :, 0:2], grad[:, 0:2]) / norm_a[:, None]
                    + mask_b[:, None] * np.einsum("kqd,kd->kq", hess[:, :, 3:5], grad[:, 3:5])
                    / norm_b[:, None])
    d_q += gain * grad
    h_bar = lf_h + gamma * (norm_a + mask_b * norm_b) + gain * h

    grad_h_bar = np.concatenate([d_q[:, 0:3], d_nu[:, 0:3], d_q[:, 3:6], d_nu[:, 3:6]], axis=1)
    grad_h_bar[:, 6:] *= mask_b[:, None]
    f = drift(states, vessel)
    lf_h_bar = (np.einsum("ks,ks->k", grad_h_bar[:, :6], f[a])
                + np.einsum("ks,ks->k", grad_h_bar[:, 6:], f[b]))
    gain_u, gain_r = vessel.input_gain
    lg_h_bar = np.stack([grad_h_bar[:, 3] * gain_u, grad_h_bar[:, 5] * gain_r,
                         grad_h_bar[:, 9] * gain_u, grad_h_bar[:, 11] * gain_r], axis=1)
    push = gamma * (_norms(grad_h_bar[:, 0:2]) + _norms(grad_h_bar[:, 6:8]))
    return BarrierTerms(h=h, h_bar=h_bar, grad_h_bar=grad_h_bar, lf_h_bar=lf_h_bar,
                        lg_h_bar=lg_h_bar, push_h_bar=push)


def clf_terms(states: np.ndarray, spec: SafetySpec, vessel: VesselParams,
              gamma: float) -> ClfTerms:
    """``V``, ``L_f V``, ``L_g V`` and the current's worst case ``gamma |dV/dp|`` per agent."""
    v, grad = clf_geometry(states, spec)
    lf_v = np.einsum("ns,ns->n", grad, drift(states, vessel))
    lg_v = grad[:, [3, 5]] * vessel.input_gain
    return ClfTerms(v=v, grad_v=grad, lf_v=lf_v, lg_v=lg_v, push_v=gamma * _norms(grad[:, 0:2]))
