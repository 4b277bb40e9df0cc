"""Vessel model: the paper's 3-DOF surge/sway/yaw dynamics (case-study eq.), vectorized over agents.

State of one agent, in this order: ``x, y, psi, u, v, r``. Controls: ``tau_u`` (surge force, N) and
``tau_r`` (yaw moment, N m). The water current enters ``x_dot, y_dot`` only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from marine_env.validation import is_real

STATE_DIM = 6
CONTROL_DIM = 2
X, Y, PSI, U, V, R = range(STATE_DIM)


@dataclass(frozen=True)
class VesselParams:
    """Rigid-body and hydrodynamic parameters (paper's Table I naming) and input bounds.

    Units: masses kg (``m33`` kg m^2), linear drag N s/m (``n_r``: N m s), quadratic drag
    N s^2/m^2 (``n_rr``: N m s^2), ``tau_u_max`` N, ``tau_r_max`` N m.
    """

    m11: float = 5.5404
    m22: float = 9.6572
    m33: float = 1.536
    x_u: float = -2.3015
    x_uu: float = -8.2845
    y_v: float = -8.0149
    y_vv: float = -23.689
    n_r: float = -0.0048
    n_rr: float = -0.0089
    tau_u_max: float = 20.0
    tau_r_max: float = 3.0

    def __post_init__(self) -> None:
        for name in ("m11", "m22", "m33", "tau_u_max", "tau_r_max"):
            value = getattr(self, name)
            if not (is_real(value) and value > 0):
                raise ValueError(f"VesselParams.{name}={value!r}: expected a finite value > 0")
        for name in ("x_u", "x_uu", "y_v", "y_vv", "n_r", "n_rr"):
            value = getattr(self, name)
            if not (is_real(value) and value <= 0):
                raise ValueError(
                    f"VesselParams.{name}={value!r}: expected a finite value <= 0 (drag dissipates)"
                )

    @property
    def tau_max(self) -> np.ndarray:
        """Box half-widths ``[tau_u_max, tau_r_max]``."""
        return np.array([self.tau_u_max, self.tau_r_max])

    @property
    def input_gain(self) -> np.ndarray:
        """Diagonal of g: ``u_dot = tau_u / m11``, ``r_dot = tau_r / m33``."""
        return np.array([1.0 / self.m11, 1.0 / self.m33])

    def terminal_speeds(self) -> np.ndarray:
        """Steady surge speed and yaw rate reached under the full input (drag balance)."""

        def root(lin: float, quad: float, force: float) -> float:
            a, b = -quad, -lin
            return float((-b + np.sqrt(b * b + 4 * a * force)) / (2 * a))

        return np.array(
            [root(self.x_u, self.x_uu, self.tau_u_max), root(self.n_r, self.n_rr, self.tau_r_max)]
        )


#: The default set: Table I with its third mass (printed "1536", labelled m22) read as
#: ``m33 = 1.536 kg m^2`` (a lost decimal point; ~m L^2/12 plus added inertia for a 5.5 kg, ~1 m
#: hull). The paper gives no input bounds; these are 20 N surge (top speed ~1.4 m/s) and
#: 3 N m yaw moment.
DEFAULT_VESSEL = VesselParams()
#: Table I exactly as printed: its second ``m22`` (1536) taken as ``m33``; the yaw time constant
#: m33/|N_r| is then ~3e5 s and the vehicle can hardly turn under the same input bounds.
PAPER_AS_PRINTED = VesselParams(m33=1536.0)

VESSELS = {"default": DEFAULT_VESSEL, "paper_as_printed": PAPER_AS_PRINTED}


def drift(states: np.ndarray, params: VesselParams) -> np.ndarray:
    """f(X) of the case-study model for all agents, shape (N, 6) -> (N, 6)."""
    psi, u, v, r = states[:, PSI], states[:, U], states[:, V], states[:, R]
    c, s = np.cos(psi), np.sin(psi)
    out = np.empty_like(states)
    out[:, X] = u * c - v * s
    out[:, Y] = u * s + v * c
    out[:, PSI] = r
    out[:, U] = (params.m22 * v * r + params.x_u * u + params.x_uu * np.abs(u) * u) / params.m11
    out[:, V] = (-params.m11 * u * r + params.y_v * v + params.y_vv * np.abs(v) * v) / params.m22
    out[:, R] = (
        (params.m11 - params.m22) * u * v + params.n_r * r + params.n_rr * np.abs(r) * r
    ) / params.m33
    return out


def input_matrix(states: np.ndarray, params: VesselParams) -> np.ndarray:
    """g(X) for all agents, shape (N, 6, 2); constant for this model."""
    g = np.zeros((states.shape[0], STATE_DIM, CONTROL_DIM))
    g[:, U, 0] = 1.0 / params.m11
    g[:, R, 1] = 1.0 / params.m33
    return g


def derivative(
    states: np.ndarray, tau: np.ndarray, current: np.ndarray, params: VesselParams
) -> np.ndarray:
    """X_dot = f(X) + g(X) tau + d, with d = (w_x, w_y, 0, 0, 0, 0) (paper's case-study eq.)."""
    out = drift(states, params)
    out[:, U] += tau[:, 0] / params.m11
    out[:, R] += tau[:, 1] / params.m33
    out[:, X] += current[:, 0]
    out[:, Y] += current[:, 1]
    return out


def rk4_step(states, tau, current_fn, t: float, h: float, params: VesselParams) -> np.ndarray:
    """One classical RK4 step of length ``h``; ``current_fn(t, states) -> (N, 2)``."""
    k1 = derivative(states, tau, current_fn(t, states), params)
    s2 = states + 0.5 * h * k1
    k2 = derivative(s2, tau, current_fn(t + 0.5 * h, s2), params)
    s3 = states + 0.5 * h * k2
    k3 = derivative(s3, tau, current_fn(t + 0.5 * h, s3), params)
    s4 = states + h * k3
    k4 = derivative(s4, tau, current_fn(t + h, s4), params)
    return states + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
