"""Train PPO (one shared MlpPolicy over the agents, CPU, torch on one thread) on marine_env:
shielded, unshielded, or unshielded with a Lagrangian safety cost; from scratch or as a
residual on NominalPolicy. A thin CLI over :func:`agents.rl.training.train`.

Usage::

    python -m scripts.train_rl --out results/rl                                  # shielded
    python -m scripts.train_rl --out results/rl --variant shielded lagrangian    # side by side
    python -m scripts.train_rl --out results/rl_res --residual 0.5               # residual
    python -m scripts.train_rl --out results/rl_vel --action velocity            # set-points
    python -m scripts.train_rl --out results/smoke --sim-steps 20000 --eval-every 0    # smoke run
    python -m scripts.train_rl --out results/rl --resume results/rl/shielded/model.zip

Budgets count simulated agent-steps (env steps x agents). Each variant writes under
``<out>/<variant>/``: ``config.json``, SB3's logs (stdout, ``progress.csv``, TensorBoard
events), ``eval/evaluations.npz`` (held-out seeds >= 10000), ``checkpoints/``, ``model.zip``
with ``model.json`` (sidecar) and ``model_vecnormalize.pkl``, ``train.json``; and under
``<out>``: ``learning_curves.png``, ``reach_vs_violations.png``, ``train_summary.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from agents import cli_args
from agents.bench.output import json_safe, machine, versions
from agents.plots import learning_curves, reach_vs_violations
from agents.rl.extra import require_sb3
from agents.rl.lagrangian import LagrangianConfig
from agents.rl.setpoint import ACTIONS, SetpointConfig
from agents.rl.train_config import LR_SCHEDULES, RL_SHIELD, PPOConfig, TrainConfig
from agents.rl.training import train
from agents.rl.vec_env import FEATURES
from marine_env import compile_notice

VARIANTS = ("shielded", "unshielded", "lagrangian")


def config_of(args, variant: str):
    """The :class:`agents.rl.train_config.TrainConfig` of ``variant`` under the command line."""
    env = {"n_agents": args.n_agents, "scenario": args.scenario, "current": args.current,
           "gamma": args.gamma, "noise": args.noise, "eps": args.eps}
    if args.max_time is not None:
        env["max_time"] = args.max_time
    ppo = PPOConfig(n_steps=args.n_steps, batch_size=args.batch_size, n_epochs=args.n_epochs,
                    learning_rate=args.lr, lr_schedule=args.lr_schedule, gamma=args.discount,
                    ent_coef=args.ent_coef, log_std_init=args.log_std_init,
                    net_arch=tuple(args.net_arch))
    lagrangian = (LagrangianConfig(lr=args.lagrangian_lr, limit=args.cost_limit)
                  if variant == "lagrangian" else None)
    return TrainConfig(
        env=env, shield=variant == "shielded",
        shield_config={**RL_SHIELD, "view.barrier": args.view_barrier,
                       "view.decel": args.view_decel}, decision_interval=args.decision_interval,
        residual_scale=args.residual, action=args.action,
        setpoint=SetpointConfig(u_max=args.u_max, u_reverse=args.u_reverse, r_max=args.r_max),
        features=tuple(args.features), norm_obs=args.norm_obs,
        norm_reward=args.norm_reward, shaping=args.shaping, goal_shaping=args.goal_shaping,
        intervention=args.intervention, objective=args.objective,
        lagrangian=lagrangian, ppo=ppo, sim_steps=args.sim_steps, seed=args.seed,
        eval_seeds=tuple(range(args.eval_seed, args.eval_seed + args.eval_episodes)),
        eval_every=args.eval_every, checkpoint_every=args.checkpoint_every,
        n_envs=args.n_envs, workers=args.workers)


def parse_args(argv=None) -> argparse.Namespace:
    """The command line; the defaults of the run's settings are the config dataclasses' own
    (:class:`agents.rl.train_config.TrainConfig`, ``PPOConfig``, ``SetpointConfig``,
    ``LagrangianConfig``, ``RL_SHIELD``); only the checkpoint cadence differs (a library call
    writes none)."""
    t, o, sp, lag = TrainConfig(), PPOConfig(), SetpointConfig(), LagrangianConfig()
    p = cli_args.parser("train_rl", __doc__, out="results/rl",
                        progress="no progress bar, no stdout log")
    p.add_argument("--variant", nargs="+", choices=VARIANTS, default=["shielded"],
                   metavar="VARIANT", help=f"what to train ({', '.join(VARIANTS)}; one or "
                   "more, each under <out>/<variant>)")
    p.add_argument("--sim-steps", type=int, default=t.sim_steps,
                   help="budget per variant in simulated agent-steps")
    p.add_argument("--residual", type=float, default=None, metavar="SCALE",
                   help="act as clip(nominal + SCALE * a): a residual on NominalPolicy "
                        "(default: none, the policy acts alone)")
    p.add_argument("--action", choices=ACTIONS, default=None,
                   help="torque: a is the normalized tau; velocity: a is a surge-speed / "
                        "yaw-rate set-point, an inner loop gives tau every env step "
                        "(agents.rl.setpoint) (default: velocity; torque with --residual)")
    p.add_argument("--u-max", type=float, default=sp.u_max,
                   help="velocity: top surge set-point, m/s")
    p.add_argument("--u-reverse", type=float, default=sp.u_reverse,
                   help="velocity: top reverse surge set-point, m/s")
    p.add_argument("--r-max", type=float, default=sp.r_max,
                   help="velocity: top yaw-rate set-point, rad/s")
    p.add_argument("--decision-interval", type=int, default=t.decision_interval,
                   help="env steps a decision is held (the shield filters every env step)")
    p.add_argument("--features", nargs="*", default=list(t.features), choices=FEATURES,
                   help="extra observation features (clf: sqrt(2 V(x_hat)); bearing: sin, cos "
                        "of the goal's bearing from the bow)")
    p.add_argument("--shaping", type=float, default=t.shaping, help="weight of the potential "
                   "shaping gamma Phi' - Phi, Phi = -sqrt(2V) (0: none)")
    p.add_argument("--goal-shaping", type=float, default=t.goal_shaping,
                   help="weight of the potential term -log(1 + V / V_goal), steep near the goal "
                        "set")
    p.add_argument("--objective", choices=("task", "violate"), default="task",
                   help="violate: a learned red team, rewarded for driving its true barriers "
                        "up through the shield (agents.rl.redteam_reward)")
    p.add_argument("--intervention", type=float, default=t.intervention,
                   help="penalty per unit of |a_applied - a_proposed| per env step")
    p.add_argument("--norm-obs", action=argparse.BooleanOptionalAction, default=t.norm_obs,
                   help="normalize the observations (VecNormalize)")
    p.add_argument("--norm-reward", action=argparse.BooleanOptionalAction,
                   default=t.norm_reward, help="normalize the rewards (VecNormalize)")
    p.add_argument("--lagrangian-lr", type=float, default=lag.lr, help="dual step size")
    p.add_argument("--cost-limit", type=float, default=lag.limit,
                   help="violating agent-steps allowed per agent-episode")
    p.add_argument("--n-steps", type=int, default=o.n_steps,
                   help="PPO decisions per agent/rollout")
    p.add_argument("--batch-size", type=int, default=o.batch_size, help="PPO minibatch size")
    p.add_argument("--n-epochs", type=int, default=o.n_epochs,
                   help="PPO epochs over each rollout")
    p.add_argument("--lr", type=float, default=o.learning_rate, help="PPO learning rate")
    p.add_argument("--lr-schedule", choices=LR_SCHEDULES, default=o.lr_schedule,
                   help="linear: the learning rate falls to 0 over the run")
    p.add_argument("--discount", type=float, default=o.gamma, help="PPO gamma per decision")
    p.add_argument("--ent-coef", type=float, default=o.ent_coef, help="PPO entropy coefficient")
    p.add_argument("--log-std-init", type=float, default=o.log_std_init,
                   help="initial log standard deviation of the Gaussian policy")
    p.add_argument("--net-arch", type=int, nargs="+", default=list(o.net_arch),
                   help="hidden layer widths of the policy and value MLPs")
    p.add_argument("--view-barrier", choices=["braking", "paper"],
                   default=RL_SHIELD["view.barrier"],
                   help="the shield's view barrier (shields.rows.rd2)")
    p.add_argument("--view-decel", type=float, default=RL_SHIELD["view.decel"],
                   help="the braking view barrier's share of the yaw authority")
    p.add_argument("--n-envs", type=int, default=t.n_envs,
                   help="scenarios per rollout, one batched env (their agents side by side, "
                        "one shared policy)")
    p.add_argument("--workers", type=int, default=t.workers,
                   help="processes the scenarios are split over (1: this process)")
    cli_args.add(p, "seed", t.seed, help="seed of the run: PPO's and the training scenarios'")
    cli_args.add_env(p)
    p.add_argument("--eval-episodes", type=int, default=len(t.eval_seeds),
                   help="held-out scenarios per evaluation, on seeds EVAL_SEED, EVAL_SEED + 1, "
                        "...")
    p.add_argument("--eval-seed", type=int, default=t.eval_seeds[0],
                   help="first held-out seed of the evaluations during training (kept apart "
                        "from scripts.evaluate's 10000 + k, on which the final figures are "
                        "measured)")
    p.add_argument("--eval-every", type=int, default=t.eval_every, help="simulated agent-steps "
                   "between held-out evaluations (0: none)")
    p.add_argument("--checkpoint-every", type=int, default=1_000_000,
                   help="simulated agent-steps between checkpoints (0: none)")
    p.add_argument("--resume", type=cli_args.existing("file", "a model.zip of train_rl"),
                   default=None, metavar="ZIP",
                   help="a model.zip to continue, its _vecnormalize.pkl beside it (default: "
                        "start afresh)")
    args = p.parse_args(argv)
    if args.resume is not None:
        if len(args.variant) != 1:
            p.error(f"--resume {args.resume}: continues one --variant, not "
                    f"{' '.join(args.variant)}")
        stats = args.resume.with_name(args.resume.stem + "_vecnormalize.pkl")
        if not stats.is_file():
            p.error(f"--resume {args.resume}: expected its observation statistics {stats} "
                    "beside it")
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    compile_notice()  # the first run compiles the numba kernels: say so
    try:
        require_sb3()
        configs = {v: config_of(args, v) for v in args.variant}
    except (ImportError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    args.out.mkdir(parents=True, exist_ok=True)
    formats = ("csv", "tensorboard") if args.no_progress else ("stdout", "csv", "tensorboard")
    runs, dirs, files = {}, {}, []
    for variant, config in configs.items():
        dirs[variant] = args.out / variant
        runs[variant] = train(config, dirs[variant], resume=args.resume,
                              progress=not args.no_progress, formats=formats)
        files += runs[variant]["files"]
        run = runs[variant]
        print(f"{variant}: {run['sim_agent_steps']} simulated agent-steps in {run['cpu_s']:.0f} "
              f"CPU-s ({run['sim_agent_steps_per_cpu_s']:.0f}/CPU-s), "
              f"{run['cum_unsafe_agent_steps']} violating agent-steps, "
              f"{run['cum_fallback_steps']} fallback agent-steps", flush=True)
    curves = learning_curves(runs, args.out / "learning_curves.png", dirs)
    scatter = reach_vs_violations(runs, args.out / "reach_vs_violations.png")
    summary = args.out / "train_summary.json"
    summary.write_text(json.dumps(json_safe({
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "argv": sys.argv[1:] if argv is None else list(argv),
        "runs": {k: {key: v for key, v in run.items() if key != "history"}
                 for k, run in runs.items()},
        "versions": versions("stable_baselines3", "torch", "gymnasium", "pettingzoo"),
        "machine": machine()}), indent=2))
    files += [str(curves), str(scatter), str(summary)]
    print("wrote:")
    for path in files:
        print(f"  {path}")
    return {"files": files, "runs": runs}


if __name__ == "__main__":
    main()
