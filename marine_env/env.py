"""The PettingZoo parallel environment of N underactuated marine vehicles."""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from marine_env.config import EnvConfig
from marine_env.disturbances import CriticalDirection, Current, EstimationNoise
from marine_env.observations import observation_size, observations
from marine_env.physics import integrate_step, integrate_step_near, pack_vessel
from marine_env.reach import displacement_budget, full_pairs, report_pairs
from marine_env.rewards import reward_terms
from marine_env.safety import BarrierLayout, clf_geometry, step_summary
from marine_env.scenarios import RANDOMIZED, Scenario, make_scenario
from marine_env.step_info import step_infos
from marine_env.validation import (
    action_array,
    check_finite_step,
    joint_action,
    real_number,
)
from marine_env.vessel import CONTROL_DIM, STATE_DIM, VesselParams, drift, input_matrix

#: Above this N the true-state pair report is limited to the pairs that can matter within the
#: step (``marine_env.reach``); at and below it every pair is evaluated (faster there, measured
#: by ``scripts.bench_env --pair-n``).
FULL_PAIRS_MAX_N = 256


class MarineVehiclesEnv(ParallelEnv):
    """N underactuated marine vehicles that must reach their goals in T_bar, keep their point of
    interest in view and keep apart, in a bounded water current, seen through a bounded
    estimation error (Garg & Panagou, case study).

    ## Dynamics
    Per agent ``X = (x, y, psi, u, v, r)`` follows the paper's surge/sway/yaw model
    (``marine_env.vessel``) with the current ``w`` (``|w| <= gamma``) on ``x_dot, y_dot``. The
    control is held for ``dt`` and integrated by RK4 on ``substeps`` equal sub-steps.

    ## Action space
    ``Box(-1, 1, (2,), float32)`` per agent: ``(tau_u / tau_u_max, tau_r / tau_r_max)``. Any
    float/int/uint array, sequence or torch tensor is read as float64; finite values outside the
    box are clipped (counted in ``info["action_clipped"]``). Non-numbers (bool, string, bytes,
    complex, datetime, objects) raise ``TypeError``; a wrong shape, NaN/inf, an integer beyond
    float64, a missing or unknown agent raise ``ValueError``; each names the agent and leaves
    the env unchanged (``marine_env.validation.action_array``).

    ## Observation space
    ``Box(-inf, inf, (10 + 4 K,), float32)``, computed from ``x_hat`` only; layout in
    ``marine_env.observations``.

    ## Rewards
    Progress toward the goal, a bonus on first arrival in the goal set ``{V <= goal_level}``, a
    penalty on any true-state violation during the step, a control-effort term
    (``marine_env.config.RewardConfig``). The terms are in ``info[agent]["reward_terms"]``.

    ## State
    ``state()``: the true joint state, ``state_space``: ``Box(-inf, inf, (6 N,), float64)``.

    ## Start state and episode end
    The scenario's initial states (at rest, strictly inside every safe set). Agents are never
    terminated: after reaching its goal an agent keeps being simulated and must hold the goal set
    (the paper's guarantee is reaching within T_bar and staying). All agents are truncated at
    ``max_time`` (default ``t_bar + 10 s``), i.e. after ``max_cycles`` steps (either may be
    given). If the integration leaves the finite numbers (an unstable ``VesselParams``, say),
    ``step`` raises :class:`NonFiniteStateError` naming the agents and the parameters, and the
    env keeps its state from before the step.

    ## Seeding
    One generator draws the scenario, the current's parameters and the estimation noise.
    ``reset(seed=s)`` reseeds it (Gymnasium's ``seeding.np_random(s)``) and a later ``reset()``
    continues its stream: the episodes after a seeded reset are reproducible, those of a copy of
    a seeded env included. An env never seeded draws a fresh generator from OS entropy at every
    ``reset()``, so its copies (SuperSuit's ``concat_vec_envs_v1`` pickles one env into every
    copy) start different episodes; seeding such a vector env with ``venv.reset(seed=s)``
    resets copy ``k`` with ``s + k`` in process (SuperSuit's worker processes each holding
    several copies hand out overlapping seeds: process ``i``'s copy ``j`` gets ``s + i + j``).

    ## Info (true state, evaluated at every sub-step; maxima over the step)
    ``h_ij`` (array over neighbours, in agent order without self), ``h_ij_max``, ``h_R``,
    ``h_phi``, ``h_c`` (keep-off of the point of interest), ``h_max``, ``V``, ``collision``,
    ``fov_violation`` (any of ``h_R``, ``h_phi``, ``h_c`` > 0), ``nearest_distance`` (min over
    the step), ``goal_reached``, ``goal_time``, ``action_clipped``, ``reward_terms``, ``t``.

    With ``limit_pairs`` (default for N > ``FULL_PAIRS_MAX_N``) the pairs are evaluated at the
    sub-steps only where the reach bound of ``marine_env.reach`` says they can become active or
    be an agent's closest approach: every key above keeps its value, except the entries of
    ``h_ij`` for the other pairs, which are ``-inf`` (not evaluated; proven inactive, their
    ``h_ij <= d_s^2 - (d(0) - rho_i - rho_j)^2 < 0``).

    ## Arguments
    See :class:`marine_env.config.EnvConfig` (``n_agents, scenario, current, gamma, noise, eps,
    dt, substeps, t_bar, max_time, max_cycles, vessel, render_mode, n_neighbors, h_bar_gain,
    start_gap, reward``).

    ## For a shield (read-only)
    ``scenario`` (geometry, T_bar, arena), ``vessel`` (parameters, input bounds), ``gamma``,
    ``eps``, ``dt``, ``layout`` (barrier stacking), ``drift(X)``, ``input_matrix(X)``,
    ``x_hat`` (the current estimate, (N, 6)), ``action_scale`` (``tau_max``).

    ## Version history
    * v0: initial release.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "name": "marine_vehicles_v0",
                "is_parallelizable": True, "render_fps": 20}

    def __init__(self, config: EnvConfig | None = None, **kwargs) -> None:
        if config is not None and not isinstance(config, EnvConfig):
            raise TypeError(f"config={config!r}: expected an EnvConfig or None")
        if config is not None and kwargs:
            raise TypeError(f"pass either config or keyword arguments, not both (got config and "
                            f"{sorted(kwargs)})")
        self.config = config if config is not None else EnvConfig(**kwargs)
        cfg = self.config
        self.render_mode = cfg.render_mode
        self.vessel: VesselParams = cfg.vessel_params
        self.gamma, self.eps, self.dt = float(cfg.gamma), float(cfg.eps), float(cfg.dt)
        self.possible_agents = [f"vessel_{i}" for i in range(cfg.n_agents)]
        self.agent_name_mapping = {a: i for i, a in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        self.layout = BarrierLayout(cfg.n_agents)
        self.limit_pairs = cfg.n_agents > FULL_PAIRS_MAX_N
        self.pair_fallbacks = 0  # steps whose reach budget failed (recomputed on all pairs)
        self._all_pairs = None
        self._np_random, self._np_random_seed = seeding.np_random(None)
        self._seeded = False  # reset(seed=...) makes the stream reproducible (see reset)
        self.scenario = self._build_scenario()
        self.action_scale = self.vessel.tau_max
        self._packed_vessel = pack_vessel(self.vessel)
        self._action_spaces = {a: spaces.Box(-1.0, 1.0, (CONTROL_DIM,), np.float32)
                               for a in self.possible_agents}
        size = observation_size(cfg.n_neighbors)
        self._observation_spaces = {a: spaces.Box(-np.inf, np.inf, (size,), np.float32)
                                    for a in self.possible_agents}
        self._state_space = spaces.Box(-np.inf, np.inf, (cfg.n_agents * STATE_DIM,), np.float64)
        self._max_cycles: int | None = cfg.max_cycles
        self._states: np.ndarray | None = None
        self._x_hat: np.ndarray | None = None
        self._renderer = None

    # -- spaces -----------------------------------------------------------------------------
    def observation_space(self, agent: str) -> spaces.Box:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self._action_spaces[agent]

    @property
    def state_space(self) -> spaces.Box:
        """The space of :meth:`state` (the same object every call)."""
        return self._state_space

    # -- model access for shields -----------------------------------------------------------
    def drift(self, states: np.ndarray) -> np.ndarray:
        """f(X) for all agents (N, 6)."""
        return drift(states, self.vessel)

    def input_matrix(self, states: np.ndarray) -> np.ndarray:
        """g(X) for all agents (N, 6, 2)."""
        return input_matrix(states, self.vessel)

    @property
    def x_hat(self) -> np.ndarray:
        """The current state estimate (N, 6) that observations and shields see (a copy)."""
        if self._x_hat is None:
            raise RuntimeError("x_hat is undefined before reset(); call reset() first")
        return self._x_hat.copy()

    @property
    def t_bar(self) -> float:
        return self.scenario.t_bar

    @property
    def max_time(self) -> float:
        if self._max_cycles is not None:
            return self._max_cycles * self.dt
        return self.config.max_time if self.config.max_time is not None else self.t_bar + 10.0

    @property
    def max_cycles(self) -> int:
        """Steps per episode (all agents are truncated after it): ``max_time / dt``. Settable
        (as PettingZoo's tests do); it then applies from the current step on."""
        if self._max_cycles is not None:
            return self._max_cycles
        return int(round(self.max_time / self.dt))

    @max_cycles.setter
    def max_cycles(self, value: int) -> None:
        count = real_number("max_cycles", value, integer=True)
        if count < 1:
            raise ValueError(f"max_cycles={value!r}: expected an integer >= 1")
        self._max_cycles = count
        self._steps_total = count

    @property
    def time(self) -> float:
        return self._step_count * self.dt

    def state(self) -> np.ndarray:
        """True joint state, (N * 6,) float64, agent-major in the order x, y, psi, u, v, r."""
        if self._states is None:
            raise RuntimeError("state() is undefined before reset(); call reset() first")
        return self._states.reshape(-1).copy()

    # -- episode ----------------------------------------------------------------------------
    def _build_scenario(self) -> Scenario:
        cfg = self.config
        scenario = make_scenario(cfg.scenario, cfg.n_agents, self._np_random, self.vessel,
                                 self.gamma, cfg.h_bar_gain, cfg.start_gap)
        if cfg.t_bar is not None:
            scenario = replace(scenario, t_bar=float(cfg.t_bar))
        return scenario

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start an episode; ``(observations, infos)``, seeded as the class docstring's
        "Seeding" says."""
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
                raise TypeError(f"reset(seed={seed!r}): expected None or an int >= 0")
            if seed < 0:
                raise ValueError(f"reset(seed={seed!r}): expected None or an int >= 0")
            self._np_random, self._np_random_seed = seeding.np_random(int(seed))
            self._seeded = True
        elif not self._seeded:
            self._np_random, self._np_random_seed = seeding.np_random(None)
        if options is not None and not isinstance(options, dict):
            raise TypeError(f"reset(options={options!r}): expected None or a dict")
        if self.config.scenario in RANDOMIZED or self._states is None:
            self.scenario = self._build_scenario()
        spec = self.scenario.safety
        critical = CriticalDirection(spec, self.layout)
        self._current = Current(self.config.current, self.gamma, spec)
        self._noise = EstimationNoise(self.config.noise, self.eps, self.config.n_agents, critical,
                                      self.config.eps_weights)
        self._current.reset(self._np_random)
        self._noise.reset(self._np_random)
        self._spec = spec
        self._states = self.scenario.initial_states.copy()
        self._step_count = 0
        if self._renderer is not None:
            self._renderer.reset(self.scenario, self._current)
        self._steps_total = self.max_cycles
        self._goal_time = np.full(self.config.n_agents, np.nan)
        self._dist = self._goal_distance(self._states)
        self._observe()
        self.agents = list(self.possible_agents)
        value, _ = clf_geometry(self._states, spec)
        self._mark_arrivals(value)
        infos = {a: {"V": float(value[i]), "goal_reached": bool(value[i] <= spec.goal_level)}
                 for i, a in enumerate(self.agents)}
        return self._obs_dict(), infos

    def _goal_distance(self, states: np.ndarray) -> np.ndarray:
        return np.linalg.norm(states[:, :2] - self.scenario.goals, axis=1)

    def _observe(self) -> None:
        self._x_hat = self._states + self._noise.sample(self._states, self._np_random)
        time_left = (self.t_bar - self.time) / self.t_bar
        self._obs = observations(self._x_hat, self.scenario.goals, self.scenario.poi,
                                 self.config.n_neighbors, time_left)

    def _obs_dict(self) -> dict:
        return {a: self._obs[i] for i, a in enumerate(self.agents)}

    def _mark_arrivals(self, value: np.ndarray) -> np.ndarray:
        new = (value <= self._spec.goal_level) & np.isnan(self._goal_time)
        self._goal_time[new] = self.time
        return new

    def validate_actions(self, actions: dict) -> tuple[np.ndarray, np.ndarray]:
        """Check a joint action; returns the clipped (N, 2) array and the per-agent clip count.

        Raises ``ValueError``/``TypeError`` naming the agent and the problem
        (:meth:`validate_action`); never changes the env.
        """
        self._check_running()
        return joint_action(actions, self.agents, CONTROL_DIM)

    def validate_action(self, agent: str, action) -> np.ndarray:
        """One live agent's action as a finite float64 ``(2,)`` array (not clipped); raises
        ``ValueError``/``TypeError`` naming the agent and the problem. The AEC form checks each
        agent's action with it at that agent's own turn."""
        self._check_running()
        if agent not in self.agents:
            raise ValueError(f"unknown agent {agent!r}; expected one of {self.agents}")
        return action_array(agent, action, CONTROL_DIM)

    def _check_running(self) -> None:
        if self._states is None:
            raise RuntimeError("step() called before reset(); call reset() first")
        if not self.agents:
            raise RuntimeError("step() called after the episode ended; call reset() first")

    def _integrate(self, tau: np.ndarray):
        """The step's end state, the worst true barrier values over its sub-steps and the pair
        list they are stacked on (``marine_env.reach``; every pair unless ``limit_pairs``)."""
        cur, n = self._current, self.config.n_agents
        if self.limit_pairs:
            budget = displacement_budget(self._states, self.vessel, self.gamma, self.dt)
            lists = report_pairs(self._states[:, :2], budget, self._spec.safety_distance)
            worst = np.full(len(lists.pairs) + 3 * n, -np.inf)
            states, ok = integrate_step_near(
                self._states, tau, self._packed_vessel, cur.model_id, cur.gamma, cur.direction,
                cur.phase, cur.geometry, lists.pairs, lists.ptr, lists.idx, budget, self.time,
                self.dt, self.config.substeps, worst)
            if ok or not np.isfinite(states).all():
                return states, worst, lists.pairs
            self.pair_fallbacks += 1
            warnings.warn(f"step from t={self.time:g} s: a vessel left its reach budget "
                          "(marine_env.reach); the step is recomputed on every pair",
                          RuntimeWarning, stacklevel=3)
        if self._all_pairs is None:
            self._all_pairs = full_pairs(n).pairs
        pairs = self._all_pairs
        worst = np.full(pairs.shape[0] + 3 * n, -np.inf)
        states = integrate_step(self._states, tau, self._packed_vessel, cur.model_id, cur.gamma,
                                cur.direction, cur.phase, cur.geometry, pairs, self.time,
                                self.dt, self.config.substeps, worst)
        return states, worst, pairs

    def step(self, actions: dict):
        joint, n_clipped = self.validate_actions(actions)
        return self._advance(joint, n_clipped)

    def step_array(self, joint: np.ndarray):
        """:meth:`step` for the joint action as one finite ``(N, 2)`` float array in agent order
        (what ``shields.Shield`` applies), clipped into the box without the dict's per-agent
        checks; anything else raises ``ValueError`` naming what was expected."""
        self._check_running()
        n = len(self.agents)
        if (type(joint) is not np.ndarray or joint.shape != (n, CONTROL_DIM)
                or joint.dtype != np.float64 or not np.isfinite(joint).all()):
            raise ValueError(f"step_array: expected a finite float64 array of shape "
                             f"({n}, {CONTROL_DIM}), got {getattr(joint, 'shape', joint)!r}")
        clipped = np.minimum(np.maximum(joint, -1.0), 1.0)
        return self._advance(clipped, (clipped != joint).sum(axis=1))

    def _advance(self, joint: np.ndarray, n_clipped: np.ndarray):
        tau = joint * self.action_scale
        spec, n = self._spec, self.config.n_agents
        states, worst, pairs = self._integrate(tau)
        check_finite_step(states, worst, pairs, self.agents, self.time, self.dt,
                          self.config.substeps, self.vessel)
        pair_max, view_max, nearest, rows = step_summary(worst, pairs, n, spec.safety_distance)
        self._states = states
        self._step_count += 1
        self._observe()
        value, _ = clf_geometry(states, spec)
        arrived = self._mark_arrivals(value)
        dist = self._goal_distance(states)
        unsafe = np.maximum(pair_max, view_max) > 0.0
        terms = reward_terms(self.config.reward, self._dist, dist, arrived, unsafe, joint)
        self._dist = dist
        done = self._step_count >= self._steps_total
        t, p = self.time, len(pairs)
        view = worst[p:].reshape(3, n).T  # h_R, h_phi, h_c
        infos = step_infos(self.agents, t, rows, pair_max, view_max, value, nearest,
                           self._goal_time, n_clipped, terms, view)
        rewards = dict(zip(self.agents, terms[:, -1].tolist()))
        observations_ = self._obs_dict()
        terminations = {a: False for a in self.agents}
        truncations = {a: done for a in self.agents}
        if done:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return observations_, rewards, terminations, truncations, infos

    # -- rendering --------------------------------------------------------------------------
    def render(self):
        if self.render_mode is None:
            import gymnasium
            gymnasium.logger.warn("render() called without a render_mode; pass "
                                  "render_mode='rgb_array' or 'human'")
            return None
        if self._states is None:
            raise RuntimeError("render() called before reset(); call reset() first")
        if self._renderer is None:
            from marine_env.render import Renderer
            self._renderer = Renderer(self.scenario, self._current,
                                      human=self.render_mode == "human")
        frame = self._renderer.draw(self._states, self.time)
        return frame if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

