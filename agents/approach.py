"""A planning proposal for the goal task under a current: an observer of each vessel's
state and of the current, and a sampling planner over approach manoeuvres.

The pure-QP controller (:class:`agents.ZeroPolicy` under the shield) is greedy over one step: it
stalls beside its goal when a cross current pushes it off the line and its bow is held on the
point of interest (sway is unactuated), the CLF-CBF deadlock the paper leaves out of scope (its
remark after Theorem 1). :class:`ApproachPlanner` plans over seconds instead:

- *Observer* (:class:`Observer`): per vessel a model-based predictor (the vessel model driven by
  the input the shield applied) corrected toward the estimate ``x_hat``; per axis a steady
  Kalman filter of ``(position, current)`` with the current a random walk, its measurement noise
  ``eps / sqrt(8)`` (the RMS per component of the env's ``uniform`` error), so that the current
  is read from where the vessel goes against where its water velocity takes it.
- *Planner* (:mod:`agents.approach_plan`): every step each vessel's candidate manoeuvres (steer
  to an aim point around the goal and brake, then drift; or drift now) are rolled out under the
  estimated current and scored on the paper's ``V`` and time, keeping the bow in the view cone.
- *Station keeping*: once a vessel's estimated ``V`` has been below ``hold_level``, each
  rollout also pays for the time it spends out of the set after its best step, and hold
  candidates (steer to a point just short of the goal on the line from the point of interest,
  and stay there) compete with the rest. Drifting, the entry's last leg, lets a cross current
  carry a vessel out within seconds; past the goal point its bearing flips behind the bow and
  ``V`` jumps out of the set (0.005 at rest 0.1 m short of it, 0.197 at 0.1 m past it).

The shield behind it keeps every barrier; the planner only proposes. Its shield is
:data:`SHIELD_OPTIONS`: the barrier rows without the CLF rows (the planner is the
convergence layer; with them the QP pulls toward the paper's one-step rate and reaches less:
4/10 against 8/10 seeds at gamma 0.3, eps 0, seeds 0-9), their slack gains cheap so that the QP
does not brake a vessel far from every boundary.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.approach_plan import candidates, plan
from agents.base import stack
from marine_env.physics import derivative_kernel, pack_vessel
from marine_env.safety import _clf_kernel, wrap_angle
from marine_env.vessel import DEFAULT_VESSEL, VesselParams

#: ``ShieldConfig`` options for the shield behind the planner (module docstring).
SHIELD_OPTIONS = {"clf": False, "qp.cbf_slack_weight": 0.01}


@dataclass(frozen=True)
class PlannerConfig:
    """Planner settings (validated). ``cone=None``: ``max(0.15, 0.8 - 1.2 eps)`` rad, the bow's
    allowed offset from the point of interest, narrowed with the estimation error: at
    ``eps = 0.5`` the shield's robust view rows fall back when the estimate's heading redraws
    past their cone (0.2 rad halved those fallbacks against 0.6 on seeds 0-4)."""

    radii: tuple = (0.6, 1.2, 2.0, 3.0)  # m, aim-point circles around the goal
    directions: int = 8
    caps: tuple = (0.6, 1.0, 1.4)  # m/s, speed caps of the steering candidates
    via: bool = False  # each aim point also as a waypoint on to the goal
    horizon: float = 5.0  # s
    step: float = 0.2  # s, rollout step
    time_weight: float = 0.05  # per s
    brake: float = 0.2  # m/s^2, the braking profile's deceleration
    release: float = 0.3  # m: within this of its aim point a candidate drifts
    cone: float | None = None  # rad
    fov_margin: float = 0.1  # rad inside the view half-angle before the rollout is penalized
    keep_off_margin: float = 0.3  # m outside the keep-off disc
    hysteresis: float = 0.02
    hold: tuple = (0.15, 0.3)  # m short of the goal: hold candidates (``approach_plan.HOLD``)
    hold_level: float = 0.08  # V below which a vessel holds, and the stay term's level
    hold_weight: float = 1.0  # weight of the stay term (0: score the entry alone)
    hold_gain: float = 0.5  # 1/s, the hold candidates' speed per metre to their point
    hold_turn: float = 1.0  # the hold candidates' cost of turning the bow (per rad^2)
    heading_gain: float = 1.5  # 1/s^2
    yaw_damping: float = 2.5  # 1/s
    surge_gain: float = 1.5  # 1/s
    reverse_speed: float = 0.6  # m/s astern at most
    current_walk: float | None = None  # m/s per step, the current's random walk (None: by eps)
    position_walk: float = 0.005  # m per step, the position model's error
    velocity_gain: float = 0.2  # observer gain on heading and velocities (1 at eps = 0)

    def __post_init__(self) -> None:
        positive = ("horizon", "step", "brake", "release", "heading_gain", "yaw_damping",
                    "surge_gain", "reverse_speed", "position_walk", "hold_gain")
        for name in positive:
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"PlannerConfig.{name}={value!r}: expected a finite value > 0")
        for name in ("time_weight", "fov_margin", "keep_off_margin", "hysteresis", "hold_level",
                     "hold_weight", "hold_turn"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"PlannerConfig.{name}={value!r}: expected a finite value >= 0")
        if self.step > self.horizon:
            raise ValueError(f"PlannerConfig.step={self.step!r}: expected <= horizon "
                             f"({self.horizon!r})")
        if not (isinstance(self.directions, int) and self.directions >= 1):
            raise ValueError(f"PlannerConfig.directions={self.directions!r}: expected an int >= 1")
        for name in ("radii", "caps", "hold"):
            values = np.asarray(getattr(self, name), dtype=float)
            may_be_empty = name == "hold"  # no hold candidates: the entry alone
            if values.ndim != 1 or (values.size == 0 and not may_be_empty) \
                    or not np.all(values > 0):
                what = "a tuple" if may_be_empty else "a non-empty tuple"
                raise ValueError(f"PlannerConfig.{name}={getattr(self, name)!r}: expected "
                                 f"{what} of values > 0")
        if self.cone is not None and not (0 < self.cone < np.pi):
            raise ValueError(f"PlannerConfig.cone={self.cone!r}: expected None or in (0, pi)")
        if self.current_walk is not None and not self.current_walk > 0:
            raise ValueError(f"PlannerConfig.current_walk={self.current_walk!r}: expected None "
                             f"or > 0")
        if not 0 < self.velocity_gain <= 1:
            raise ValueError(f"PlannerConfig.velocity_gain={self.velocity_gain!r}: expected a "
                             f"value in (0, 1]")


class Observer:
    """Goal-relative state and current of every vessel from the observations (module
    docstring). ``update(obs, tau)`` takes the stacked observations and the input applied on
    the last step (N, 2) in N and N m; ``state`` (N, 6), ``current`` (N, 2), ``poi`` (N, 2)."""

    def __init__(self, dt: float, eps: float, vessel: VesselParams, config: PlannerConfig):
        self.dt, self.eps, self.config = float(dt), float(eps), config
        self.vp = pack_vessel(vessel)
        walk = config.current_walk if config.current_walk is not None else (
            0.03 if eps == 0 else 0.01)  # tuned on seeds 0-9
        self.noise = max(eps / np.sqrt(8.0), 1e-3)
        self.q = np.diag([config.position_walk ** 2, walk ** 2])
        self.state = None

    @staticmethod
    def measure(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Goal-relative state (N, 6) and point of interest (N, 2) in the world frame from the
        observation layout of ``marine_env.observations``."""
        sin, cos = obs[:, 2], obs[:, 3]
        psi = np.arctan2(sin, cos)
        bx, by = obs[:, 0], obs[:, 1]
        x, y = -(cos * bx - sin * by), -(sin * bx + cos * by)
        poi = np.stack([x + obs[:, 7] * np.cos(psi + obs[:, 8]),
                        y + obs[:, 7] * np.sin(psi + obs[:, 8])], axis=1)
        return np.stack([x, y, psi, obs[:, 4], obs[:, 5], obs[:, 6]], axis=1), poi

    def reset(self, obs: np.ndarray) -> None:
        self.state, self.poi = self.measure(obs)
        self.current = np.zeros((len(obs), 2))
        self.count = 1
        self.cov = np.diag([max(self.eps, 1e-3) ** 2, 0.3 ** 2])

    def update(self, obs: np.ndarray, tau: np.ndarray) -> None:
        z, poi = self.measure(obs)
        rate = np.empty_like(self.state)
        derivative_kernel(self.state, np.ascontiguousarray(tau, dtype=np.float64),
                          self.current, self.vp, rate)
        predicted = self.state + self.dt * rate
        innovation = z - predicted
        innovation[:, 2] = wrap_angle(innovation[:, 2])
        transition = np.array([[1.0, self.dt], [0.0, 1.0]])
        cov = transition @ self.cov @ transition.T + self.q
        gain = cov[:, 0] / (cov[0, 0] + self.noise ** 2)
        self.cov = cov - np.outer(gain, cov[0])
        k = 1.0 if self.eps == 0 else self.config.velocity_gain
        predicted += np.array([gain[0], gain[0], k, k, k, k]) * innovation
        predicted[:, 2] = wrap_angle(predicted[:, 2])
        self.state = predicted
        self.current = self.current + gain[1] * innovation[:, :2]
        self.count += 1
        self.poi = self.poi + (poi - self.poi) / self.count  # fixed: its running mean


class ApproachPlanner:
    """The planning proposal (module docstring). ``predict(observations, env)`` takes the env's
    ``dt``, declared ``eps``, vessel and goal ``V`` at each episode's first step when ``env`` is
    given (the constructor's values otherwise; :meth:`for_env` takes them at once) and reads
    the input the shield applied on the last step from ``env.last_report`` when ``env`` is a
    :class:`shields.Shield` (else its own last proposal). A new episode is detected from the
    observation's time-to-``T_bar`` rising (or call :meth:`reset`)."""

    def __init__(self, dt: float = 0.05, eps: float = 0.0, vessel: VesselParams = DEFAULT_VESSEL,
                 c1: float = 0.3, c2: float = 0.5, goal_blend_radius: float = 0.5,
                 fov_half_angle: float = np.pi / 3, keep_off: float = 2.0,
                 config: PlannerConfig | None = None):
        self.config = config if config is not None else PlannerConfig()
        self._configure(dt, eps, vessel, c1, c2, goal_blend_radius, fov_half_angle, keep_off)
        self.cand = candidates(self.config.radii, self.config.directions, self.config.caps,
                               self.config.via, self.config.hold)
        self.reset()

    def _configure(self, dt, eps, vessel, c1, c2, goal_blend_radius, fov_half_angle, keep_off):
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"ApproachPlanner: dt={dt!r}, expected a finite value > 0")
        if not (np.isfinite(eps) and eps >= 0):
            raise ValueError(f"ApproachPlanner: eps={eps!r}, expected a finite value >= 0")
        cfg = self.config
        self.eps, self.vessel = float(eps), vessel
        self.observer = Observer(dt, eps, vessel, cfg)
        self.vp = np.concatenate([pack_vessel(vessel), vessel.tau_max])
        self.gains = np.array([cfg.heading_gain, cfg.yaw_damping, cfg.surge_gain,
                               cfg.reverse_speed, cfg.hold_gain, cfg.hold_turn])
        self.cone = cfg.cone if cfg.cone is not None else max(0.15, 0.8 - 1.2 * eps)
        self.fov = fov_half_angle - cfg.fov_margin
        self.keep_off = keep_off + cfg.keep_off_margin if keep_off > 0 else 0.0
        self.clf = (float(c1), float(c2), float(goal_blend_radius) ** 2)

    def configure_for(self, env) -> None:
        """Take ``env``'s step, declared ``eps``, vessel and goal ``V`` and view geometry."""
        base = env.unwrapped
        scenario = base.scenario
        self._configure(base.dt, base.eps, base.vessel, scenario.c1, scenario.c2,
                        scenario.goal_blend_radius, scenario.fov_half_angle, scenario.keep_off)

    @classmethod
    def for_env(cls, env, config: PlannerConfig | None = None) -> ApproachPlanner:
        planner = cls(config=config)
        planner.configure_for(env)
        return planner

    def reset(self) -> None:
        self._time_left = np.inf
        self._tau = None
        self.best = None
        self.score = None

    def _applied(self, env) -> np.ndarray:
        report = getattr(env, "last_report", None)
        if report is not None:
            return np.asarray(report.applied, dtype=np.float64) * self.vessel.tau_max
        return self._tau

    def predict(self, observations: dict, env=None) -> dict[str, np.ndarray]:
        agents, obs = stack(observations)
        obs = obs.astype(np.float64)
        time_left = float(obs[0, -1])
        if self._tau is None or time_left > self._time_left + 1e-9 or len(obs) != len(self._tau):
            if env is not None and hasattr(env.unwrapped, "scenario"):
                self.configure_for(env)  # each episode: the env's own dt, eps and geometry
            self.observer.reset(obs)
            self.best = np.full(len(obs), -1, dtype=np.int64)
            self.entered = np.zeros(len(obs), dtype=bool)
        else:
            self.observer.update(obs, self._applied(env))
        self._time_left = time_left
        ob, cfg = self.observer, self.config
        value, _ = _clf_kernel(np.ascontiguousarray(ob.state), np.zeros((len(obs), 2)),
                               *self.clf)
        self.entered |= value <= cfg.hold_level
        hold = np.where(self.entered, cfg.hold_weight, 0.0)
        self.best, tau, self.score = plan(
            np.ascontiguousarray(ob.state), np.ascontiguousarray(ob.current),
            np.ascontiguousarray(ob.poi), self.cand, self.vp, self.gains, self.cone, self.fov,
            self.keep_off, cfg.brake, cfg.release, cfg.horizon, cfg.step, cfg.time_weight,
            *self.clf, self.best, cfg.hysteresis, cfg.hold_level, hold)
        actions = np.clip(tau / self.vessel.tau_max, -1.0, 1.0)
        self._tau = actions * self.vessel.tau_max
        return {a: actions[i].astype(np.float32) for i, a in enumerate(agents)}
