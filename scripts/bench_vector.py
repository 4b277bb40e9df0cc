"""Raw rollout throughput, unshielded and shielded: agent-steps per CPU-second of
``marine_env.vector_env`` (B scenarios in one compiled call per step) against a loop over B
``marine_env.parallel_env`` (one ``env.step`` each), and of ``shields.VectorShield`` over it
against a loop over B ``shields.Shield`` (the RL shield, ``clf=False``), side by side in one run.

Cells: B in ``--num-envs`` (1, 8, 64, 256) x N in ``--n-agents`` (4, 16), both kinds per cell, in
the interleaved rounds of ``agents.bench.rounds``; the env flags (``--scenario`` random,
``--current``, ``--noise``, ...) apply to both. Each timed block is measured with
``time.process_time`` (the CPU time of the whole process) and gives one CPU time per step;
throughput = ``B N / median``. Actions are uniform in the box, drawn before timing (64 sets,
cycled; the loop's as dicts built beforehand), episodes are long enough that none ends during
timing (so no reset is timed), and scenario ``b`` is seeded ``SEED + b`` in both. The vector
case runs ``--steps`` steps at B N = 256, as many agent-steps at the other cells (within 1/4 to
4 times the steps); the loop case a tenth of that. With ``vmas`` importable (not a dependency),
VMAS's ``navigation`` scenario on the CPU is timed in the same cells.

Targets at B = 64, N = 4: ``vector_env >= 1e6`` agent-steps per CPU-s; shielded
(``VectorShield``) ``>= 2e5``, and the shielded over the unshielded CPU time ``<= 3``.

Usage::

    python -m scripts.bench_vector --out results/bench_vector          # full run, ~1 minute
    python -m scripts.bench_vector --out results/smoke --quick          # smoke run

Writes ``<out>/bench_vector.json`` and ``<out>/bench_vector.png``; ``--strict`` exits with
status 1 when the target fails.
"""

from __future__ import annotations

import importlib.util
import sys
import time
from itertools import cycle, islice

import numpy as np

import marine_env
from agents import cli_args
from agents.bench import cli, output, rounds, stats
from shields import Shield, VectorShield

DEFAULTS = {"n_agents": ((4, 16), (4,)), "steps": (2000, 40), "min_steps": (10, 5),
            "warmup": (20, 3), "rounds": (5, 2)}
NUM_ENVS, QUICK_NUM_ENVS = (1, 8, 64, 256), (1, 8)
ACTION_SETS = 64
TARGET_CELL, TARGET = (64, 4), 1e6  # vector_env at (B, N), agent-steps per CPU-s, at least
SHIELDED_TARGET, SHIELDED_RATIO = 2e5, 3.0  # VectorShield there: at least; its cost, at most
KINDS = ("vector", "loop", "vector+shield", "loop+shield", "vmas")
SHIELD = {"clf": False}  # the RL shield (agents.rl)


class RolloutCase(rounds.Case):
    """``steps`` steps of B scenarios of N agents: ``kind`` "vector" (``vector_env``), "loop"
    (B single envs), either with "+shield" (``VectorShield``, B ``Shield``s) or "vmas"."""

    def __init__(self, kind: str, num_envs: int, n: int, steps: int, warmup: int, seed: int,
                 env_kwargs: dict) -> None:
        super().__init__(f"{kind} B={num_envs} N={n}", steps, warmup)
        self.kind, self.num_envs, self.n, self.seed = kind, num_envs, n, seed
        self.env_kwargs = dict(env_kwargs, n_agents=n, max_cycles=warmup + steps + 10)
        self.done = 0  # steps run since the reset

    def build(self) -> None:
        b, n = self.num_envs, self.n
        rng = np.random.default_rng([self.seed, KINDS.index(self.kind), b, n])
        draws = rng.uniform(-1.0, 1.0, (ACTION_SETS, b, n, 2)).astype(np.float32)
        if self.kind.startswith("vector"):
            self.env = marine_env.vector_env(b, seed=self.seed, **self.env_kwargs)
            stepper = VectorShield(self.env, **SHIELD) if self.kind.endswith("shield") \
                else self.env
            stepper.reset()
            self.actions = cycle(list(draws))
            self._step = stepper.step
        elif self.kind.startswith("loop"):
            self.envs = [marine_env.parallel_env(**self.env_kwargs) for _ in range(b)]
            if self.kind.endswith("shield"):
                self.envs = [Shield(env, **SHIELD) for env in self.envs]
            for k, env in enumerate(self.envs):
                env.reset(seed=self.seed + k)
            agents = self.envs[0].possible_agents
            self.actions = cycle([[dict(zip(agents, d)) for d in batch] for batch in draws])
            steps = [env.step for env in self.envs]

            def step(batch):
                for env_step, action in zip(steps, batch):
                    env_step(action)
            self._step = step
        else:
            self._build_vmas()

    def _build_vmas(self) -> None:
        import vmas

        self.env = vmas.make_env(scenario="navigation", num_envs=self.num_envs, device="cpu",
                                 continuous_actions=True, seed=self.seed, n_agents=self.n)
        self.env.reset()
        self.actions = cycle([self.env.get_random_actions() for _ in range(ACTION_SETS)])
        self._step = self.env.step

    def run(self, count: int, timed: bool) -> None:
        step, actions = self._step, list(islice(self.actions, count))
        t0 = time.process_time()
        for action in actions:
            step(action)
        cpu = time.process_time() - t0
        self.done += count
        self._check_alive()
        if timed and count:
            self.add("cpu", [cpu / count])

    def _check_alive(self) -> None:
        """Raise if an episode ended during timing (a reset would have been timed)."""
        if self.kind.startswith("vector") and (self.env.time != self.done * self.env.dt).any():
            raise RuntimeError(f"{self.label}: an episode ended during timing")
        if self.kind.startswith("loop"):
            for env in self.envs:
                rounds.check_alive(env, self.n, self.label)

    def close(self) -> None:
        if self.kind.startswith("loop"):
            for env in self.envs:
                env.close()
        elif self.kind.startswith("vector"):
            self.env.close()

    def stats(self) -> dict:
        median_s = self.summary("cpu")["median"] / 1e6
        return {"kind": self.kind, "num_envs": self.num_envs, "n_agents": self.n,
                "cpu_us_per_step": self.summary("cpu"),
                "agent_steps_per_cpu_s": self.num_envs * self.n / median_s, **self.meta()}


def steps_for(kind: str, num_envs: int, n: int, base: int, floor: int) -> int:
    """The vector case's steps: ``base`` at B N = 256, as many agent-steps elsewhere (within
    ``base / 4`` and ``4 base``); a tenth for the loop; never under ``floor``."""
    steps = min(max(base * 256 // (num_envs * n), base // 4), 4 * base)
    return max(floor, steps if kind == "vector" else steps // 10)


def table(rows: list[dict]) -> str:
    head = (f"{'B':>5}{'N':>5}  {'kind':<14}{'steps':>7}{'CPU us/step':>13}"
            f"{'agent-steps/CPU-s':>19}{'vector / loop':>15}")
    lines = [head, "-" * len(head)]
    by = {(r["kind"], r["num_envs"], r["n_agents"]): r for r in rows}
    for r in rows:
        loop = by.get((r["kind"].replace("vector", "loop"), r["num_envs"], r["n_agents"]))
        ratio = (f"{r['agent_steps_per_cpu_s'] / loop['agent_steps_per_cpu_s']:.1f}x"
                 if r["kind"].startswith("vector") and loop else "—")
        lines.append(f"{r['num_envs']:>5}{r['n_agents']:>5}  {r['kind']:<14}"
                     f"{r['timed_steps']:>7}{r['cpu_us_per_step']['median']:>13.1f}"
                     f"{r['agent_steps_per_cpu_s']:>19,.0f}{ratio:>15}")
    return "\n".join(lines)


def plot(rows: list[dict]):
    fig, ax = output.figure(1, (7.0, 5.0))
    styles = {"vector": "o-", "loop": "s--", "vector+shield": "o-.", "loop+shield": "s:",
              "vmas": "^:"}
    for kind in KINDS:
        for n in sorted({r["n_agents"] for r in rows}):
            mine = [r for r in rows if (r["kind"], r["n_agents"]) == (kind, n)]
            if mine:
                ax.plot([r["num_envs"] for r in mine], [r["agent_steps_per_cpu_s"] for r in mine],
                        styles[kind], label=f"{kind} N={n}")
    ax.axhline(TARGET, color="tab:green", ls=":", lw=1.2,
               label=f"target: vector B={TARGET_CELL[0]} N={TARGET_CELL[1]} >= {TARGET:g}")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    num_envs = sorted({r["num_envs"] for r in rows})
    ax.set_xticks(num_envs, [str(b) for b in num_envs])
    ax.set_xlabel("scenarios B")
    ax.set_ylabel("agent-steps per CPU-second")
    ax.set_title("rollout throughput, unshielded and shielded", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    return fig


def main(argv: list[str] | None = None) -> int:
    p = cli.parser("bench_vector", __doc__, DEFAULTS)
    p.add_argument("--num-envs", type=int, nargs="+",
                   help=f"scenarios B per cell (default: {' '.join(map(str, NUM_ENVS))}; "
                        f"quick: {' '.join(map(str, QUICK_NUM_ENVS))})")
    cli_args.add(p, "scenario", "random")
    for name, default in (("current", "none"), ("gamma", 0.0), ("noise", "none"), ("eps", 0.0)):
        cli_args.add(p, name, default)
    args = cli.parse(p, argv, min_n=1)
    args.num_envs = list(dict.fromkeys(args.num_envs or (QUICK_NUM_ENVS if args.quick
                                                         else NUM_ENVS)))
    if min(args.num_envs) < 1:
        p.error(f"--num-envs {' '.join(map(str, args.num_envs))}: expected B >= 1")
    head = output.header("bench_vector", "agent-steps per CPU-second, vector_env vs a loop "
                         "over single envs", argv, args)
    env_kwargs = {"scenario": args.scenario, "current": args.current, "gamma": args.gamma,
                  "noise": args.noise, "eps": args.eps}
    has_vmas = importlib.util.find_spec("vmas") is not None
    kinds = KINDS if has_vmas else KINDS[:-1]
    cases = [RolloutCase(kind, b, n, steps_for(kind, b, n, args.steps, args.min_steps),
                         args.warmup, args.seed, env_kwargs)
             for n in args.n_agents for b in args.num_envs for kind in kinds]
    wall = rounds.run_interleaved(cases, args.rounds, args.seed, not args.no_progress)
    rows = [c.stats() for c in cases]
    by = {(r["kind"], r["num_envs"], r["n_agents"]): r for r in rows}
    ratios = [{"num_envs": b, "n_agents": n, "shielded": shield == "+shield",
               "vector_over_loop": stats.ratio(
                   by[("vector" + shield, b, n)]["agent_steps_per_cpu_s"],
                   by[("loop" + shield, b, n)]["agent_steps_per_cpu_s"])}
              for n in args.n_agents for b in args.num_envs for shield in ("", "+shield")]
    cell = by.get(("vector", *TARGET_CELL))
    shielded = by.get(("vector+shield", *TARGET_CELL))
    where = f"B={TARGET_CELL[0]} N={TARGET_CELL[1]}"
    targets = {
        "vector_b64_n4_agent_steps_per_cpu_s": stats.target(
            f"vector_env {where} agent-steps per CPU-s",
            cell["agent_steps_per_cpu_s"] if cell else None, TARGET, "min", "/s"),
        "shielded_b64_n4_agent_steps_per_cpu_s": stats.target(
            f"VectorShield {where} agent-steps per CPU-s",
            shielded["agent_steps_per_cpu_s"] if shielded else None, SHIELDED_TARGET, "min",
            "/s"),
        "shielded_over_unshielded_b64_n4": stats.target(
            f"VectorShield / vector_env CPU time at {where}",
            stats.ratio(cell["agent_steps_per_cpu_s"], shielded["agent_steps_per_cpu_s"])
            if cell and shielded else None, SHIELDED_RATIO, "max", "x")}
    result = {
        **head,
        "method": {
            "timer": "time.process_time around each timed block; one CPU time per step each",
            "actions": f"uniform in [-1, 1], {ACTION_SETS} sets drawn before timing, cycled",
            "envs": "vector_env(B, seed=SEED, **env flags) / parallel_env(**env flags) reset "
                    "with SEED + b; max_cycles past the steps run (no reset timed)",
            "vmas": ("vmas.make_env('navigation', num_envs=B, device='cpu', n_agents=N)"
                     if has_vmas else "not importable: not compared"),
            "total_wall_s": wall},
        "env": env_kwargs,
        "results": rows,
        "ratios": ratios,
        "targets": targets,
        "versions": output.versions("numba", "pettingzoo", "gymnasium", "vmas"),
    }
    print()
    print(table(rows))
    print()
    return output.finish(args, result, lambda: plot(rows))


if __name__ == "__main__":
    sys.exit(main())
