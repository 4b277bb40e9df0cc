"""The training route's configuration: :class:`TrainConfig` (everything a run depends on,
validated, written to ``config.json``) and :class:`PPOConfig`, the RL shield's options and the
seed ranges (training below :data:`HELD_OUT_SEED`, held out from it on)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

from agents.rl.lagrangian import LagrangianConfig
from agents.rl.redteam_reward import OBJECTIVES
from agents.rl.setpoint import SetpointConfig, check_action
from agents.rl.vec_env import _check_features
from marine_env.config import EnvConfig
from marine_env.validation import check_bool, check_choice, check_int, check_number
from shields.config import ShieldConfig

LR_SCHEDULES = ("constant", "linear")
HELD_OUT_SEED = 10_000  # evaluation seeds start here; training seeds stay below
#: the evaluations during training: apart from ``scripts.evaluate``'s ``HELD_OUT_SEED + k``,
#: on which the final figures are measured
TRAIN_EVAL_SEED = 20_000
#: The RL setting's shield options (``ShieldConfig.from_options``): a pure safety filter with the
#: braking view barrier, named in every sidecar.
RL_SHIELD = {"clf": False, "view.barrier": "braking", "view.decel": 0.9}
#: The training env's arguments where ``TrainConfig.env`` is given as a dict (over these).
TRAIN_ENV = {"n_agents": 4, "scenario": "random"}


def _positive(name: str, value, integer: bool = False) -> int | float:
    """``value`` > 0 (an integer with ``integer``), as a Python number."""
    return check_number(name, value, 0, low_open=True, integer=integer)


@dataclass(frozen=True)
class PPOConfig:
    """PPO settings; ``gamma`` is the discount per *decision* (``n_steps`` decisions per agent
    and rollout)."""

    n_steps: int = 128
    batch_size: int = 512
    n_epochs: int = 10
    learning_rate: float = 3e-4
    lr_schedule: str = "constant"  # "linear": learning_rate -> 0 over the run
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    log_std_init: float = -0.5
    net_arch: tuple[int, ...] = (64, 64)

    def __post_init__(self) -> None:
        for name in ("n_steps", "batch_size", "n_epochs"):
            _positive(f"PPOConfig.{name}", getattr(self, name), integer=True)
        for name in ("learning_rate", "clip_range"):
            _positive(f"PPOConfig.{name}", getattr(self, name))
        for name in ("gamma", "gae_lambda"):
            check_number(f"PPOConfig.{name}", getattr(self, name), 0.0, 1.0, low_open=True)
        check_choice("PPOConfig.lr_schedule", self.lr_schedule, LR_SCHEDULES)
        check_number("PPOConfig.ent_coef", self.ent_coef, 0.0)
        check_number("PPOConfig.log_std_init", self.log_std_init)
        object.__setattr__(self, "net_arch", tuple(int(n) for n in self.net_arch))


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on (written to ``config.json``).

    ``env``: the training env, an ``EnvConfig`` or its arguments (a dict, over
    :data:`TRAIN_ENV`); ``shield``: train inside the shield ``shield_config``, a
    ``ShieldConfig`` or its options (a dict for ``ShieldConfig.from_options``, default
    :data:`RL_SHIELD`). Both are validated into their configs at construction."""

    env: EnvConfig = field(default_factory=lambda: EnvConfig(**TRAIN_ENV))
    shield: bool = True
    shield_config: ShieldConfig = field(
        default_factory=lambda: ShieldConfig.from_options(RL_SHIELD))
    decision_interval: int = 5
    residual_scale: float | None = None
    #: "velocity": set-points through agents.rl.setpoint's inner loop; "torque": the normalized tau;
    #: None: velocity, or torque for a residual (which acts on tau)
    action: str | None = None
    setpoint: SetpointConfig = field(default_factory=SetpointConfig)  # used by "velocity"
    features: tuple[str, ...] = ("clf", "bearing")
    norm_obs: bool = True
    norm_reward: bool = True
    shaping: float = 1.0
    goal_shaping: float = 2.0
    intervention: float = 0.1
    objective: str = "task"  # "violate": a learned red team (agents.rl.redteam_reward)
    lagrangian: LagrangianConfig | None = None
    ppo: PPOConfig = field(default_factory=PPOConfig)
    sim_steps: int = 3_000_000
    seed: int = 0
    eval_seeds: tuple[int, ...] = tuple(range(TRAIN_EVAL_SEED, TRAIN_EVAL_SEED + 20))
    eval_every: int = 500_000  # simulated agent-steps between held-out evaluations (0: never)
    checkpoint_every: int = 0  # simulated agent-steps between checkpoints (0: never)
    threads: int = 1
    n_envs: int = 8  # scenarios per rollout (one batched env), their agents side by side
    workers: int = 1  # processes the scenarios are split over (1: stepped in this process)

    def __post_init__(self) -> None:
        def where(name: str) -> str:
            return f"TrainConfig.{name}"

        def store(name: str, value) -> None:
            object.__setattr__(self, name, value)

        if isinstance(self.env, dict):
            store("env", EnvConfig.from_options({**TRAIN_ENV, **self.env}))
        if not isinstance(self.env, EnvConfig):
            raise ValueError(f"{where('env')}={self.env!r}: expected an EnvConfig or a dict of "
                             "its arguments")
        if isinstance(self.shield_config, dict):
            store("shield_config", ShieldConfig.from_options(self.shield_config))
        if not isinstance(self.shield_config, ShieldConfig):
            raise ValueError(f"{where('shield_config')}={self.shield_config!r}: expected a "
                             "ShieldConfig or a dict of its options")
        for name in ("shield", "norm_obs", "norm_reward"):
            store(name, check_bool(where(name), getattr(self, name)))
        for name in ("n_envs", "decision_interval", "sim_steps", "threads", "workers"):
            store(name, _positive(where(name), getattr(self, name), integer=True))
        if self.workers > self.n_envs:
            raise ValueError(f"{where('workers')}={self.workers}: expected at most n_envs="
                             f"{self.n_envs} (every worker steps one scenario or more)")
        if self.residual_scale is not None:
            store("residual_scale", _positive(where("residual_scale"), self.residual_scale))
        if self.action is None:
            store("action", "torque" if self.residual_scale is not None else "velocity")
        check_action(self.action)
        if isinstance(self.setpoint, dict):
            store("setpoint", SetpointConfig(**self.setpoint))
        if not isinstance(self.setpoint, SetpointConfig):
            raise ValueError(f"{where('setpoint')}={self.setpoint!r}: expected a SetpointConfig")
        if self.action == "velocity" and self.residual_scale is not None:
            raise ValueError(f"action='velocity' with residual_scale={self.residual_scale!r}: "
                             "a residual acts on tau, not on set-points (pick one)")
        for name in ("shaping", "goal_shaping", "intervention"):
            store(name, check_number(where(name), getattr(self, name), 0.0))
        for name in ("eval_every", "checkpoint_every"):
            store(name, check_int(where(name), getattr(self, name), 0))
        check_choice(where("objective"), self.objective, OBJECTIVES)
        seeds = tuple(check_int(where("eval_seeds"), s, HELD_OUT_SEED) for s in self.eval_seeds)
        store("seed", check_int(where("seed"), self.seed, 0, HELD_OUT_SEED - 1))
        if isinstance(self.ppo, dict):
            store("ppo", PPOConfig(**self.ppo))
        if isinstance(self.lagrangian, dict):
            store("lagrangian", LagrangianConfig(**self.lagrangian))
        store("features", _check_features(self.features))
        store("eval_seeds", seeds)

    @property
    def variant(self) -> str:
        kind = "residual" if self.residual_scale is not None else "ppo"
        guard = "shielded" if self.shield else ("lagrangian" if self.lagrangian else
                                                "unshielded")
        return f"{kind}_{guard}"

    def to_json(self) -> dict:
        """JSON-ready: ``env`` as ``EnvConfig.to_options``, ``shield_config`` as
        ``ShieldConfig.as_options`` (every option), the rest as :func:`dataclasses.asdict`."""
        out = asdict(self)
        out["env"] = self.env.to_options()
        out["shield_config"] = self.shield_config.as_options()
        return out

    @classmethod
    def from_json(cls, data: dict) -> TrainConfig:
        """The config of :meth:`to_json`'s dict (and of a run's from before the grouping, whose
        ``shield_options`` were flat)."""
        data = dict(data)
        if "shield_options" in data:
            data["shield_config"] = data.pop("shield_options")
        if "subproc" in data:  # one worker process per env
            data["workers"] = data["n_envs"] if data.pop("subproc") else 1
        data["ppo"] = PPOConfig(**data.get("ppo", {}))
        data["setpoint"] = SetpointConfig(**data.get("setpoint", {}))
        if data.get("lagrangian") is not None:
            data["lagrangian"] = LagrangianConfig(**data["lagrangian"])
        return cls(**{k: tuple(v) if k in ("features", "eval_seeds") else v
                      for k, v in data.items()})


def velocity_setpoint(config: TrainConfig) -> SetpointConfig | None:
    """The set-point settings of a ``"velocity"`` config, None for ``"torque"``."""
    return config.setpoint if config.action == "velocity" else None


def with_overrides(config: TrainConfig, **changes) -> TrainConfig:
    """``config`` with top-level fields (or ``ppo_<name>`` PPO fields) replaced."""
    ppo = {k.removeprefix("ppo_"): v for k, v in changes.items() if k.startswith("ppo_")}
    top = {k: v for k, v in changes.items() if not k.startswith("ppo_")}
    if ppo:
        top["ppo"] = replace(config.ppo, **ppo)
    return replace(config, **top)
