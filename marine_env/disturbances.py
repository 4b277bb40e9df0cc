"""Water currents ``w(t, p)`` (|w| <= gamma, acting on x_dot, y_dot) and estimation errors
``n`` (``x_hat = x + n``, |n_i| <= eps over each agent's 6-vector). All seeded from the env's
generator; the adversarial ones push each vehicle toward its most critical barrier.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from marine_env.physics import CURRENT_IDS, current_velocity
from marine_env.safety import BarrierLayout, SafetySpec, barrier_geometry
from marine_env.vessel import STATE_DIM

CURRENTS = ("none", "constant", "time_varying", "field", "adversarial")
#: The current models that are one field at every vessel (a common drift; ``shields.rows.rd2``).
UNIFORM_CURRENTS = ("none", "constant", "time_varying")
NOISES = ("none", "uniform", "weighted", "bias", "adversarial")
#: Default per-component scale of the ``weighted`` noise (x, y, psi, u, v, r): at eps = 0.5 the
#: error is at most 0.5 m in position, 0.05 rad in heading and 0.05 m/s (rad/s) in the speeds.
EPS_WEIGHTS = (1.0, 1.0, 0.1, 0.1, 0.1, 0.1)


def _unit(vectors: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(vectors, axis=-1, keepdims=True)
    return np.where(norm > 1e-12, vectors / np.maximum(norm, 1e-12), 0.0)


class CriticalDirection:
    """For each agent, the gradient in its own configuration of its largest barrier ``h``
    (barriers with a vanishing position gradient skipped; on ties the pair barrier first, then
    ``h_R``, ``h_phi``, ``h_c``). The largest pair barrier ``d_s^2 - D^2`` of an agent is the one
    of its nearest other agent, found by scipy's cKDTree: O(N log N), not O(N^2)."""

    def __init__(self, spec: SafetySpec, layout: BarrierLayout) -> None:
        self.spec, self.n = spec, layout.n_agents
        self.view_layout = BarrierLayout(self.n, pair_list=())  # h_R, h_phi, h_c of each agent

    def _nearest_pair(self, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per agent the pair barrier with its nearest other agent at a distance > 5e-10 (a
        smaller one has no position gradient) and its gradient in ``p_i``; -inf if none."""
        n = self.n
        h, grad = np.full(n, -np.inf), np.zeros((n, 2))
        if n < 2:
            return h, grad
        dist, idx = cKDTree(pos).query(pos, k=2)
        near = np.where(idx[:, 0] == np.arange(n), idx[:, 1], idx[:, 0])
        for i in np.flatnonzero(dist[:, 1] <= 5e-10):  # coincident agents: skip them
            d2 = ((pos - pos[i]) ** 2).sum(axis=1)
            d2[d2 <= 2.5e-19] = np.inf
            near[i] = np.argmin(d2)
        diff = pos - pos[near]
        d2 = diff[:, 0] * diff[:, 0] + diff[:, 1] * diff[:, 1]
        ok = d2 > 1e-18
        h[ok] = self.spec.safety_distance**2 - d2[ok]
        grad[ok] = -2.0 * diff[ok]
        return h, grad

    def __call__(self, states: np.ndarray) -> np.ndarray:
        """(N, 3) gradient of the critical barrier in (x_i, y_i, psi_i)."""
        n = self.n
        h_view, grad_view, _ = barrier_geometry(states, self.spec, self.view_layout,
                                                hessian=False)
        h_pair, grad_pair = self._nearest_pair(np.ascontiguousarray(states[:, :2]))
        own = np.zeros((n, 4, 3))
        own[:, 0, :2] = grad_pair
        own[:, 1:] = grad_view[:, :3].reshape(3, n, 3).transpose(1, 0, 2)
        values = np.concatenate([h_pair[:, None], h_view.reshape(3, n).T], axis=1)
        values = np.where(np.linalg.norm(own[..., :2], axis=-1) > 1e-9, values, -np.inf)
        pick = np.argmax(values, axis=1)
        return own[np.arange(n), pick]


class Current:
    """Water current of one model (compiled in ``physics``); ``reset`` draws its parameters.

    ``none``; ``constant`` (|w| = gamma, random direction); ``time_varying`` (slowly rotating,
    gusting between 0.5 and 1.0 gamma); ``field`` (cellular eddies of ~8 m); ``adversarial`` (each
    vehicle pushed up the position gradient of its own largest barrier ``h``).
    """

    def __init__(self, model: str, gamma: float, spec: SafetySpec) -> None:
        self.model, self.gamma = model, float(gamma)
        self.model_id = CURRENT_IDS[model]
        self.geometry = np.concatenate([[spec.safety_distance, spec.fov_radius,
                                         spec.fov_half_angle, spec.keep_off],
                                        np.ravel(spec.poi)])
        self.direction, self.phase = 0.0, np.zeros(2)

    def reset(self, np_random: np.random.Generator) -> None:
        self.direction = float(np_random.uniform(-np.pi, np.pi))
        self.phase = np_random.uniform(-np.pi, np.pi, size=2)

    def __call__(self, t: float, states: np.ndarray) -> np.ndarray:
        out = np.empty((states.shape[0], 2))
        current_velocity(self.model_id, self.gamma, self.direction, self.phase, self.geometry,
                         float(t), np.ascontiguousarray(states, dtype=np.float64), out)
        return out


class EstimationNoise:
    """Estimation error of one model; ``sample`` returns ``n`` (N, 6) with ``|n_i| <= eps``.

    ``uniform``: uniform in the eps-ball (the paper's case; RMS eps/sqrt(8) per component,
    redrawn every step). ``weighted``: uniform in the ball, each component scaled by
    ``weights / max(weights)`` (still inside the eps-ball; e.g. a good position fix with a
    better heading and speed estimate). ``bias``: a constant offset of norm eps per episode.
    ``adversarial``: all of eps on the pose, along the most critical barrier's gradient (a
    stress test, not the paper's noise).
    """

    def __init__(self, model: str, eps: float, n_agents: int, critical: CriticalDirection,
                 weights=EPS_WEIGHTS) -> None:
        self.model, self.eps, self.critical = model, eps, critical
        self.bias = np.zeros((n_agents, STATE_DIM))
        weights = np.asarray(weights, dtype=np.float64)
        self.scale = weights / weights.max()

    def reset(self, np_random: np.random.Generator) -> None:
        self.bias = self.eps * _unit(np_random.standard_normal(self.bias.shape))

    def sample(self, states: np.ndarray, np_random: np.random.Generator) -> np.ndarray:
        n = states.shape[0]
        if self.model == "none" or self.eps == 0.0:
            return np.zeros((n, STATE_DIM))
        if self.model in ("uniform", "weighted"):  # uniform in the 6-ball (then scaled)
            radius = self.eps * np_random.uniform(size=(n, 1)) ** (1.0 / STATE_DIM)
            noise = radius * _unit(np_random.standard_normal((n, STATE_DIM)))
            return noise if self.model == "uniform" else noise * self.scale
        if self.model == "bias":
            return self.bias.copy()
        # adversarial: make the most critical barrier look as safe as possible
        noise = np.zeros((n, STATE_DIM))
        noise[:, :3] = -self.eps * _unit(self.critical(states))
        return noise
