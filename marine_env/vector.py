"""B scenarios of one env config stepped together, for RL throughput (Gymnasium's vector API)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from marine_env.batch_kernels import clip_actions, observe_batch, step_batch
from marine_env.batch_state import BatchNoise, BatchRows, neighbour_lists, uses_tree
from marine_env.env import MarineVehiclesEnv
from marine_env.reach import full_pairs
from marine_env.rewards import TERMS
from marine_env.validation import ActionTypeError, NonFiniteStateError, check_finite_step
from marine_env.vessel import CONTROL_DIM


class VectorStep(NamedTuple):
    """What :meth:`MarineVectorEnv.step` returns (unpacks as Gymnasium's 5-tuple)."""

    observations: np.ndarray  # (B, N, obs_dim) float32
    rewards: np.ndarray  # (B, N) float64
    terminations: np.ndarray  # (B, N) bool
    truncations: np.ndarray  # (B, N) bool
    infos: dict  # of arrays, B-leading


def seed_list(seed, num_envs: int) -> list[int] | None:
    """``None``, ``seed + b`` for an int, or the list's seeds (``num_envs`` ints >= 0)."""
    if seed is None:
        return None
    if isinstance(seed, (list, tuple, np.ndarray)):
        seeds = list(seed)
        if len(seeds) != num_envs:
            raise ValueError(f"seed={seed!r}: expected {num_envs} seeds (one per scenario), "
                             f"got {len(seeds)}")
    elif _is_seed(seed):
        seeds = [seed + b for b in range(num_envs)]
    else:
        seeds = [seed]
    bad = [s for s in seeds if not _is_seed(s)]
    if bad:
        raise ValueError(f"seed={seed!r}: {bad[0]!r} is not an int >= 0; expected None, an int "
                         "or a list of ints >= 0")
    return [int(s) for s in seeds]


def _is_seed(value) -> bool:
    return (isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
            and value >= 0)


def batch_actions(actions, shape: tuple) -> tuple[np.ndarray, np.ndarray]:
    """``actions`` (B, N, 2) as the clipped float64 array and the per-agent count of clipped
    components (B, N), as the single env clips; raises ``ActionTypeError`` (a ``TypeError``)
    for what is not numbers and ``ValueError`` for a wrong shape or NaN/inf, naming the value."""
    try:
        value = np.asarray(actions)
    except (TypeError, ValueError, RuntimeError) as err:
        raise ActionTypeError(f"actions: cannot be read as an array ({err})") from None
    if value.dtype.kind not in "fiu":
        raise ActionTypeError(f"actions: dtype {value.dtype}; expected numbers (float or int)")
    if value.shape != shape:
        raise ValueError(f"actions: shape {value.shape}, expected {shape} (num_envs, n_agents, "
                         f"{CONTROL_DIM})")
    joint = np.asarray(value, dtype=np.float64)
    clipped, n_clipped = np.empty(shape), np.empty(shape[:2], dtype=np.int64)
    bad = clip_actions(joint, clipped, n_clipped)
    if bad >= 0:
        b, i = divmod(bad, shape[1])
        raise ValueError(f"actions[{b}, {i}] = {joint[b, i].tolist()}: NaN or inf; expected "
                         "finite values")
    return clipped, n_clipped


class MarineVectorEnv(VectorEnv):
    """``num_envs`` (B) independent scenarios of one :class:`MarineVehiclesEnv` config,
    advanced in one compiled call per step (``marine_env.batch_kernels``; a second one, after
    the draws, where the estimation error is drawn per step, ``uniform``, ``weighted`` or
    ``adversarial``, or where the neighbours come from a tree, N >= 64).

    ## Equivalence
    Scenario ``b`` is, bit for bit, the single env ``marine_env.parallel_env(**env_kwargs)``
    reset with scenario ``b``'s seed and stepped with ``actions[b]``: each scenario has its own
    env (which draws its scenario, current and noise at each reset, from its own generator) and
    its steps run the single env's kernels on its rows. At N > ``env.FULL_PAIRS_MAX_N`` every
    pair is evaluated (the single env limits them, with the same values).

    ## Spaces
    ``single_action_space`` / ``single_observation_space``: one agent's, as the single env's;
    ``action_space`` ``Box(-1, 1, (B, N, 2))``, ``observation_space`` ``(B, N, obs_dim)``.

    ## Seeding
    ``reset(seed=s)`` resets scenario ``b`` with ``s + b`` (a list: its seeds); the seed given
    to the constructor is used by the first ``reset()``. An unseeded scenario draws from fresh
    OS entropy (the single env's convention).

    ## Autoreset (Gymnasium's ``AutoresetMode.SAME_STEP``)
    Episodes end by truncation (every agent of a scenario at once; agents are never
    terminated). A scenario whose episode ends at a step is reset within that step, continuing
    its generator's stream: its episodes are those of one env reset once with its seed, then
    with ``reset()`` after each episode. The step returns its first observation of the next
    episode; rewards, truncations and every info array are those of the step taken.
    ``infos["_final"]`` (B,) marks these scenarios, and ``infos["final_obs"]`` and
    ``infos["final_x_hat"]`` (present when any is marked) hold their last observation and the
    estimate it was made from.

    ## Info (dict of arrays; as the single env's per-agent info, true state)
    ``t`` (B,), ``h_ij`` (B, N, N-1), ``h_ij_max``, ``h_R``, ``h_phi``, ``h_c``, ``h_max``, ``V``,
    ``collision``, ``fov_violation``, ``nearest_distance``, ``goal_reached``, ``goal_time``
    (NaN before the arrival), ``action_clipped`` (each (B, N)), ``reward_terms`` (a dict of
    (B, N) arrays by ``rewards.TERMS``), ``_final``. ``reset`` returns ``V`` and
    ``goal_reached``.

    ## For a shield (read-only)
    ``x_hat`` and ``states`` (B, N, 6), ``scenarios``, ``vessel``, ``gamma``, ``eps``, ``dt``,
    ``action_scale``, :meth:`scenario_env`.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "name": "marine_vehicles_vector_v0"}

    def __init__(self, num_envs: int, seed=None, **env_kwargs) -> None:
        if not _is_seed(num_envs) or num_envs < 1:
            raise ValueError(f"num_envs={num_envs!r}: expected an int >= 1")
        self._first_seeds = seed_list(seed, num_envs)
        first = MarineVehiclesEnv(**env_kwargs)
        if first.render_mode is not None:
            raise ValueError(f"render_mode={first.render_mode!r}: the vector env does not "
                             "render; render one scenario with marine_env.parallel_env")
        self._envs = [first, *(MarineVehiclesEnv(**env_kwargs) for _ in range(num_envs - 1))]
        self.config, self.vessel = first.config, first.vessel
        self.gamma, self.eps, self.dt = first.gamma, first.eps, first.dt
        self.action_scale = first.action_scale
        self.possible_agents = list(first.possible_agents)
        self.num_envs, n = int(num_envs), self.config.n_agents
        agent = self.possible_agents[0]
        self.single_action_space = first.action_space(agent)
        self.single_observation_space = first.observation_space(agent)
        self.action_space = spaces.Box(-1.0, 1.0, (self.num_envs, n, CONTROL_DIM), np.float32)
        self._action_shape = self.action_space.shape
        obs_size = self.single_observation_space.shape[0]
        self.observation_space = spaces.Box(-np.inf, np.inf, (self.num_envs, n, obs_size),
                                            np.float32)
        self._pairs = full_pairs(n).pairs
        self._weights = np.array([getattr(self.config.reward, k) for k in TERMS[:4]])
        self._rows = BatchRows.empty(self.num_envs, n, obs_size)
        self._noise = BatchNoise(self.config.noise, self.eps, self.num_envs, n)
        self._vessel_row = first._packed_vessel
        # observed in the step's one call unless the error is drawn per step or the
        # neighbours come from a tree (then in a second call, after the draws)
        self._observe_in_step = not (self._noise.per_step or uses_tree(n, self.config.n_neighbors))
        self._no_near = np.empty((self.num_envs, 0, 0), dtype=np.int64)
        self._started = False

    # -- read-only views --------------------------------------------------------------------
    @property
    def states(self) -> np.ndarray:
        """The true states (B, N, 6) (a copy)."""
        return self._rows.states.copy()

    @property
    def x_hat(self) -> np.ndarray:
        """The estimates (B, N, 6) that the observations were made from (a copy)."""
        return self._rows.x_hat.copy()

    @property
    def scenarios(self) -> tuple:
        """Each scenario's :class:`marine_env.Scenario` (its current episode's)."""
        return tuple(env.scenario for env in self._envs)

    def scenario_env(self, b: int) -> MarineVehiclesEnv:
        """Scenario ``b``'s own env (read-only: what a shield reads of its model, e.g.
        ``shields.filter.FilterModel.from_env``; stepping it directly desynchronizes the
        batch)."""
        if not _is_seed(b) or b >= self.num_envs:
            raise IndexError(f"scenario {b!r}: expected an int in [0, {self.num_envs})")
        return self._envs[b]

    @property
    def time(self) -> np.ndarray:
        """Each scenario's time in its episode (B,), s."""
        return self._rows.step_count * self.dt

    # -- episode ----------------------------------------------------------------------------
    def reset(self, *, seed=None, options: dict | None = None):
        """Reset every scenario (seeded as the class docstring says); ``(obs, infos)``."""
        seeds = seed_list(seed, self.num_envs)
        if seeds is None and not self._started:
            seeds = self._first_seeds
        n = self.config.n_agents
        value, reached = np.empty((self.num_envs, n)), np.empty((self.num_envs, n), dtype=bool)
        for b, env in enumerate(self._envs):
            _, info = env.reset(seed=None if seeds is None else seeds[b], options=options)
            self._load(b)
            value[b] = [info[a]["V"] for a in env.possible_agents]
            reached[b] = [info[a]["goal_reached"] for a in env.possible_agents]
        self._started = True
        return self._rows.obs.copy(), {"V": value, "goal_reached": reached}

    def _load(self, b: int) -> None:
        self._rows.load(b, self._envs[b])
        self._noise.load(b, self._envs[b])

    def step(self, actions) -> VectorStep:
        """Advance every scenario by ``dt`` with ``actions`` (B, N, 2) in ``[-1, 1]`` (finite
        values outside are clipped, counted in ``infos["action_clipped"]``)."""
        if not self._started:
            raise RuntimeError("step() called before reset(); call reset() first")
        rows, cfg, b, n = self._rows, self.config, self.num_envs, self.config.n_agents
        joint, n_clipped = batch_actions(actions, self._action_shape)
        p = len(self._pairs)
        out, worst = np.empty_like(rows.states), np.empty((b, p + 3 * n))
        per_agent = np.empty((4, b, n))
        pair_max, view_max, nearest, value = per_agent
        h_ij, terms = np.empty((b, n, max(n - 1, 0))), np.empty((b, n, len(TERMS)))
        x_hat, obs = np.empty_like(rows.states), np.empty_like(rows.obs)
        observe = self._observe_in_step
        bad = step_batch(rows.states, joint, self.action_scale, self._vessel_row,
                         self._envs[0]._current.model_id, self.gamma, rows.direction, rows.phase,
                         rows.geo, self._pairs, rows.step_count, self.dt, cfg.substeps,
                         rows.goals, rows.clf, self._weights, rows.goal_time, rows.dist, out,
                         worst, pair_max, view_max, nearest, h_ij, value, terms, observe,
                         self._noise.fixed, rows.poi, cfg.n_neighbors, rows.t_bar,
                         self._no_near, x_hat, obs)
        if bad >= 0:
            self._raise_non_finite(bad, out, worst)
        if not observe:
            self._observe(x_hat, obs)
        rows.x_hat, rows.obs = x_hat, obs
        done = rows.step_count >= rows.steps_total
        infos = {"t": rows.step_count * self.dt, "h_ij": h_ij, "h_ij_max": pair_max,
                 "h_R": worst[:, p:p + n], "h_phi": worst[:, p + n:p + 2 * n],
                 "h_c": worst[:, p + 2 * n:], "h_max": np.maximum(pair_max, view_max), "V": value,
                 "collision": pair_max > 0.0, "fov_violation": view_max > 0.0,
                 "nearest_distance": nearest, "goal_reached": ~np.isnan(rows.goal_time),
                 "goal_time": rows.goal_time.copy(), "action_clipped": n_clipped,
                 "reward_terms": {name: terms[..., k] for k, name in enumerate(TERMS)},
                 "_final": done}
        truncations = np.repeat(done[:, None], n, axis=1)
        if done.any():
            infos["final_obs"], infos["final_x_hat"] = obs.copy(), x_hat.copy()
            for k in np.flatnonzero(done):
                self._envs[k].reset()
                self._load(k)
        return VectorStep(obs, terms[..., -1], np.zeros((b, n), dtype=bool), truncations, infos)

    def _observe(self, x_hat: np.ndarray, obs: np.ndarray) -> None:
        """The estimates and observations after a step whose error is drawn per step (or whose
        neighbours come from a tree), in the single env's order: after the integration."""
        rows, cfg = self._rows, self.config
        noise = self._noise.sample(rows.states, self._envs) if self._noise.per_step \
            else self._noise.fixed
        near = neighbour_lists(rows.states + noise, cfg.n_neighbors)
        observe_batch(rows.states, noise, rows.goals, rows.poi, cfg.n_neighbors, rows.t_bar,
                      rows.step_count, self.dt, near, x_hat, obs)

    def _raise_non_finite(self, b: int, out: np.ndarray, worst: np.ndarray) -> None:
        env, time = self._envs[b], float(self._rows.step_count[b] * self.dt)
        try:
            check_finite_step(out[b], worst[b], self._pairs, env.possible_agents, time, self.dt,
                              self.config.substeps, self.vessel)
        except NonFiniteStateError as err:
            raise NonFiniteStateError(f"scenario {b}: {err}", err.agents) from None
        raise NonFiniteStateError(f"scenario {b}: the step left the finite numbers", [])

    def close_extras(self, **kwargs) -> None:
        for env in self._envs:
            env.close()


def vector_env(num_envs: int, seed=None, **env_kwargs) -> MarineVectorEnv:
    """:class:`MarineVectorEnv` of ``num_envs`` scenarios; ``seed``: None, an int (scenario
    ``b`` gets ``seed + b``) or a list of ints; keyword arguments as :class:`EnvConfig`."""
    return MarineVectorEnv(num_envs, seed=seed, **env_kwargs)


__all__ = ["MarineVectorEnv", "VectorStep", "batch_actions", "seed_list", "vector_env"]
