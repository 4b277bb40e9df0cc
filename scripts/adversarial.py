"""Safety Monte-Carlo: proposals through the shield under currents and estimation errors.

    python -m scripts.adversarial --out results/adversarial
    python -m scripts.adversarial --no-clf --policy random nominal redteam --gamma 0 0.5 \\
        --eps 0 0.2 --noise uniform --episodes 40
    python -m scripts.adversarial --mode centralized decentralized --gamma 0.5 --eps 0.2 \
        --out results/adversarial_decentralized      # both strategies on the same seeds

A grid over policy x gamma x eps (the current and noise models fixed per run), each cell over
``--episodes`` random scenarios on seeds from ``--seed`` on (held out: the tests use seeds
below 100). Every figure is on the true state at every sub-step (``agents.rollout``): violating
episodes, the barrier of each first violation, unflagged violations (violating while
``certified``), fallback rate, certified fraction, reach by T_bar, chatter. Writes
``adversarial.json`` and ``adversarial.csv``.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json

import marine_env
from agents import cli_args
from agents.registry import POLICY_NAMES, policy_factory
from agents.rollout import monte_carlo
from agents.text_table import NA, shares_text
from shields import Shield
from shields.config import FALLBACKS, MARGINS, ShieldConfig, parse_options
from shields.report import SAFETY_STATUSES
from shields.start_gap import robust_start_gap

COLUMNS = ("scenario", "policy", "clf", "clf_row", "current", "gamma", "noise", "eps", "start_gap",
           "episodes",
           "violating_episodes", "first_violation_by_barrier", "first_violation_during_fallback",
           "unflagged_violations",
           "worst_true_h", "fallback_rate",
           "brake_steps", "certified_fraction", "reach_rate", "all_reached_episodes",
           "chatter_rate", "mean_intervention", "mode")


def run_cell(policy: str, gamma: float, eps: float, current: str, noise: str, episodes: int,
             seed: int, shield_options: dict, n_agents: int = 4, max_time: float | None = None,
             progress: bool = True, scenario: str = "random", model: str | None = None,
             start_gap: float | str | None = None) -> dict:
    """One cell of the grid: its summary (``agents.rollout.summarize``) and episodes.
    ``start_gap``: the env's (m), or ``"robust"`` for ``shields.start_gap.robust_start_gap``
    of the cell's ``gamma``, ``eps`` and current."""
    config = ShieldConfig.from_options(shield_options)
    if start_gap == "robust":
        start_gap = robust_start_gap(gamma, eps, current, config)

    def make_base():
        return marine_env.parallel_env(
            n_agents=n_agents, scenario=scenario, current=current if gamma > 0 else "none",
            gamma=gamma, noise=noise if eps > 0 else "none", eps=eps, max_time=max_time,
            start_gap=start_gap)

    def make_env():
        return Shield(make_base(), config)

    resolved = make_env().core.resolved  # the options in force in this cell

    make_policy = policy_factory(policy, model if policy == "ppo" else None)  # rl extra
    rows, summary = monte_carlo(make_env, make_policy, range(seed, seed + episodes),
                                desc=f"{policy} g={gamma} e={eps}", progress=progress)
    return {"scenario": scenario, "policy": policy,
            "mode": config.mode, "clf": config.clf, "clf_row": resolved.clf_row,
            "current": current,
            "gamma": gamma, "noise": noise, "eps": eps, "start_gap": start_gap, **summary,
            "shield": resolved.as_dict(), "per_episode": [r.as_dict() for r in rows]}


def _gap(text: str) -> float | str:
    if text == "robust":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a distance (m) or robust") from None


def main(argv: list[str] | None = None) -> list[dict]:
    parser = cli_args.parser("adversarial", __doc__)
    cli_args.add(parser, "policy", ["random"], many=True, choices=POLICY_NAMES,
                 note="redteam: into the most critical barrier; ppo: the shipped policy "
                      "(agents/pretrained) or --model; attacker: the shipped learned attacker")
    cli_args.add(parser, "model", help="saved SB3 model for --policy ppo, e.g. a red team from "
                 "`scripts.train_rl --objective violate` (default: the shipped one)")
    cli_args.add(parser, "gamma", [0.5], many=True)
    cli_args.add(parser, "eps", [0.5], many=True)
    cli_args.add(parser, "current", "adversarial")
    cli_args.add(parser, "noise", "adversarial")
    parser.add_argument("--no-clf", action="store_true", help="pure safety filter (no CLF rows)")
    parser.add_argument("--margin", default=None, choices=list(MARGINS),
                        help="estimation margins (ShieldConfig.margin: local and full bound the "
                        "eps-ball, paper is the point-gradient heuristic) (default: "
                        "ShieldConfig's, local with the view rows easing to paper's above "
                        "eps 0.25)")
    parser.add_argument("--fallback", default="elastic", choices=list(FALLBACKS),
                        help="what an infeasible QP does")
    cli_args.add(parser, "clf-row", help="form of the CLF row (ShieldConfig.goal.row) "
                 "(default: ShieldConfig's)")
    cli_args.add(parser, "mode", ["centralized"], many=True,
                 note="each on the same seeds (shields.strategies)")
    cli_args.add(parser, "shield-option", [], many=True)
    cli_args.add(parser, "episodes", 50)
    cli_args.add(parser, "seed", 20000, note="held out: the tests use seeds below 100")
    cli_args.add(parser, "n-agents", 4)
    cli_args.add(parser, "scenario", "random")
    cli_args.add(parser, "max-time", help="episode length, s (default: the env's, T_bar + 10)")
    parser.add_argument("--start-gap", default=None, type=_gap,
                        help="the random scenario's least start distance, m (EnvConfig."
                             "start_gap), or robust: inside the shield's robust pair sets "
                             "(default: the env's)")
    args = parser.parse_args(argv)
    marine_env.compile_notice()  # the first run compiles the numba kernels: say so
    if args.model is not None and "ppo" not in args.policy:
        parser.error(f"--model {args.model}: only for --policy ppo")
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    try:
        extra = parse_options(args.shield_option)
    except ValueError as error:
        parser.error(str(error))
    options = {"clf": not args.no_clf, "fallback": args.fallback, **extra}
    if args.margin is not None:
        options["margin"] = args.margin
    if args.clf_row is not None:
        options["goal.row"] = args.clf_row
    cells = [run_cell(policy, gamma, eps, args.current, args.noise, args.episodes, args.seed,
                      {**options, "mode": mode}, args.n_agents, args.max_time,
                      not args.no_progress, args.scenario, args.model, args.start_gap)
             for mode, policy, gamma, eps in itertools.product(args.mode, args.policy,
                                                               args.gamma, args.eps)]
    (out / "adversarial.json").write_text(json.dumps(cells, indent=1, default=float))
    with open(out / "adversarial.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=COLUMNS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(cells)
    print(f"{'mode':13s} {'policy':8s} {'gamma':>5s} {'eps':>5s} {'viol.ep':>8s} {'worst h':>8s} "
          f"{'fallback':>8s} {'cert.':>6s} {'reach':>6s} {'chatter':>7s} {'interv.':>7s}  "
          f"{'safety % (' + '/'.join(SAFETY_STATUSES) + ')':>24s}  "
          "first violations (of them during a fallback)")
    for c in cells:
        print(f"{c['mode']:13s} {c['policy']:8s} {c['gamma']:5.2f} {c['eps']:5.2f} "
              f"{c['violating_episodes']:4d}/{c['episodes']:<3d} {c['worst_true_h']:8.3f} "
              f"{c['fallback_rate']:8.2%} {c['certified_fraction']:6.1%} {c['reach_rate']:6.1%} "
              f"{c['chatter_rate']:7.2%} {c['mean_intervention']:7.3f}  "
              f"{shares_text(c.get('safety_shares')) or NA:>24s}  "
              f"{c['first_violation_by_barrier']} "
              f"({c['first_violation_during_fallback']})")
    print(f"wrote:\n  {out / 'adversarial.json'}\n  {out / 'adversarial.csv'}")
    return cells


if __name__ == "__main__":
    main()
