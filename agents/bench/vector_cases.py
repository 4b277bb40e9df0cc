"""The cases of ``scripts.bench_vector``: B scenarios stepped as one batch
(``marine_env.vector_env``, ``shields.VectorShield``) or in a loop of single envs
(``marine_env.parallel_env``, ``shields.Shield``), timed in CPU time; the table and the plot."""

from __future__ import annotations

import time
from itertools import cycle, islice

import numpy as np

import marine_env
from agents.bench import output, rounds
from shields import Shield, VectorShield

ACTION_SETS = 64
TARGET_CELL, TARGET = (64, 4), 1e6  # vector_env at (B, N), agent-steps per CPU-s, at least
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
