"""The B-leading arrays of :class:`marine_env.vector.MarineVectorEnv`: each scenario's state,
geometry and episode bookkeeping (:class:`BatchRows`, row ``b`` loaded from scenario ``b``'s env
at each of its resets), and the estimation error of B scenarios drawn as each scenario's own
``EstimationNoise`` draws it from its own generator (:class:`BatchNoise`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from marine_env.env import MarineVehiclesEnv
from marine_env.observations import TREE_MIN_N, nearest_neighbours
from marine_env.vessel import STATE_DIM


@dataclass
class BatchRows:
    """Row ``b`` of every array is scenario ``b`` (shapes for B scenarios of N agents).

    ``geo`` (B, 4 + 2N): ``d_s, R, alpha, d_c`` and the points of interest, as the current's
    kernels read them; ``clf`` (B, 4): goal level, ``c1``, ``c2``, ``rho_0^2`` of the goal CLF;
    ``steps_total`` the step count at which the episode is truncated."""

    states: np.ndarray  # (B, N, 6) true states
    x_hat: np.ndarray  # (B, N, 6) estimates
    obs: np.ndarray  # (B, N, obs_dim) float32
    goals: np.ndarray  # (B, N, 2)
    poi: np.ndarray  # (B, N, 2)
    geo: np.ndarray  # (B, 4 + 2N)
    clf: np.ndarray  # (B, 4)
    t_bar: np.ndarray  # (B,)
    direction: np.ndarray  # (B,) current direction
    phase: np.ndarray  # (B, 2) current phases
    step_count: np.ndarray  # (B,) int64
    steps_total: np.ndarray  # (B,) int64
    goal_time: np.ndarray  # (B, N), NaN until the first arrival
    dist: np.ndarray  # (B, N) distance to the goal

    @classmethod
    def empty(cls, num_envs: int, n_agents: int, obs_size: int) -> BatchRows:
        b, n = num_envs, n_agents
        return cls(states=np.zeros((b, n, STATE_DIM)), x_hat=np.zeros((b, n, STATE_DIM)),
                   obs=np.zeros((b, n, obs_size), dtype=np.float32), goals=np.zeros((b, n, 2)),
                   poi=np.zeros((b, n, 2)), geo=np.zeros((b, 4 + 2 * n)), clf=np.zeros((b, 4)),
                   t_bar=np.ones(b), direction=np.zeros(b), phase=np.zeros((b, 2)),
                   step_count=np.zeros(b, dtype=np.int64),
                   steps_total=np.ones(b, dtype=np.int64), goal_time=np.full((b, n), np.nan),
                   dist=np.zeros((b, n)))

    def load(self, b: int, env: MarineVehiclesEnv) -> None:
        """Row ``b`` from ``env`` just reset (its start state, estimate, observation, scenario,
        current and bookkeeping)."""
        spec, current = env.scenario.safety, env._current
        self.states[b], self.x_hat[b], self.obs[b] = env._states, env._x_hat, env._obs
        self.goals[b], self.poi[b] = spec.goals, spec.poi
        self.geo[b] = current.geometry
        self.clf[b] = (spec.goal_level, spec.c1, spec.c2, spec.goal_blend_radius**2)
        self.t_bar[b] = env.t_bar
        self.direction[b], self.phase[b] = current.direction, current.phase
        self.step_count[b], self.steps_total[b] = env._step_count, env._steps_total
        self.goal_time[b], self.dist[b] = env._goal_time, env._dist


class _Replay:
    """Stands in for a generator in ``EstimationNoise.sample`` with draws already taken: the
    B scenarios' own draws stacked as those of one generator of B N agents, so that the noise
    formula of ``marine_env.disturbances`` runs once on all of them (elementwise, the same
    numbers as per scenario)."""

    def __init__(self, uniform: np.ndarray, normal: np.ndarray) -> None:
        self._draws = {"uniform": uniform, "standard_normal": normal}

    def _take(self, name: str, shape: tuple) -> np.ndarray:
        draws = self._draws[name]
        if draws.shape != tuple(shape):
            raise ValueError(f"{name}({shape}): the replayed draws have shape {draws.shape}")
        return draws

    def uniform(self, size: tuple) -> np.ndarray:
        return self._take("uniform", size)

    def standard_normal(self, size: tuple) -> np.ndarray:
        return self._take("standard_normal", size)


class BatchNoise:
    """The estimation error ``n`` (B, N, 6) of B scenarios, each as its env's ``EstimationNoise``
    draws it from its env's generator (``marine_env.disturbances``): ``none`` (or ``eps = 0``)
    zeros and ``bias`` its episode's offset, neither drawing at a step (``fixed``); ``uniform``
    and ``weighted`` a draw per step from each scenario's generator, in the single env's order
    (:meth:`sample`); ``adversarial`` per scenario from its true state. The draws stay in each
    scenario's NumPy generator and the formula in NumPy, not in the compiled step: NumPy's
    vectorized ``power`` differs from the compiled one in the last bit, which would break the
    equality with the single env."""

    def __init__(self, model: str, eps: float, num_envs: int, n_agents: int) -> None:
        self.model = model if eps != 0.0 else "none"
        self.fixed = np.zeros((num_envs, n_agents, STATE_DIM))
        self.drawn = self.model in ("uniform", "weighted")
        self._uniform = np.empty((num_envs, n_agents, 1))
        self._normal = np.empty((num_envs, n_agents, STATE_DIM))

    @property
    def per_step(self) -> bool:
        """Whether :meth:`sample` must run at every step (else ``fixed`` is the error)."""
        return self.model in ("uniform", "weighted", "adversarial")

    def load(self, b: int, env: MarineVehiclesEnv) -> None:
        """Row ``b``'s episode offset (``bias``) from ``env`` just reset."""
        if self.model == "bias":
            self.fixed[b] = env._noise.bias

    def sample(self, states: np.ndarray, envs: list[MarineVehiclesEnv]) -> np.ndarray:
        """This step's error for the true ``states`` (B, N, 6), drawn from ``envs[b]``'s
        generator for scenario ``b`` (``rng.random`` is ``uniform(0, 1)`` draw for draw)."""
        if not self.drawn:
            return np.stack([env._noise.sample(s, env._np_random)
                             for env, s in zip(envs, states)])
        # the rows are views taken here, not kept: a pickled copy would hold them apart from
        # the buffers they view
        for env, uniform, normal in zip(envs, self._uniform, self._normal):
            env._np_random.random(out=uniform)
            env._np_random.standard_normal(out=normal)
        flat = (-1, STATE_DIM)
        replay = _Replay(self._uniform.reshape(-1, 1), self._normal.reshape(flat))
        return envs[0]._noise.sample(states.reshape(flat), replay).reshape(states.shape)


def uses_tree(n_agents: int, n_neighbors: int) -> bool:
    """Whether the single env finds the observed neighbours with a tree
    (``marine_env.observations.observations``)."""
    return n_neighbors > 0 and n_agents >= max(TREE_MIN_N, n_neighbors + 1)


def neighbour_lists(x_hat: np.ndarray, n_neighbors: int) -> np.ndarray:
    """The K nearest neighbours (B, N, K) of each scenario where the single env finds them with
    a tree (:func:`uses_tree`), else (B, 0, 0) (the kernel's own search)."""
    b, n = x_hat.shape[:2]
    if not uses_tree(n, n_neighbors):
        return np.empty((b, 0, 0), dtype=np.int64)
    return np.stack([nearest_neighbours(x[:, :2], n_neighbors) for x in x_hat])
