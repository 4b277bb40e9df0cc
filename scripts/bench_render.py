"""Frames per second of ``env.render()`` (``render_mode="rgb_array"``, 600 x 600 px).

Each timed frame is one ``env.step`` (actions drawn beforehand, uniform in the Box) followed by
one ``env.render()``; the render call alone is timed with ``time.perf_counter_ns``. The scenario
is ``paper`` at N = 4 (``random`` otherwise) under the ``time_varying`` current (gamma = 0.3),
so that the current's field is redrawn every frame too. Cases are timed in interleaved rounds
(``agents.bench.rounds``); episodes are long enough that none ends during timing.

Target: ``frames/s at N = 4 >= 60`` (median render time <= 16.7 ms).

Usage::

    python -m scripts.bench_render --out results/bench_render          # N = 2, 4, 8, 16
    python -m scripts.bench_render --out results/smoke --quick         # smoke run (N = 4)

Writes ``<out>/bench_render.json`` and ``<out>/bench_render.png`` (frames/s vs N).
"""

from __future__ import annotations

import sys
import time

import numpy as np

import marine_env
from agents.bench import cli, output, rounds, stats

DEFAULTS = {"n_agents": ((2, 4, 8, 16), (4,)), "steps": (400, 30), "min_steps": (100, 30),
            "warmup": (20, 5), "rounds": (4, 1)}
FPS_N, FPS_TARGET = 4, 60.0


class RenderCase(rounds.Case):
    """``env.step`` then the timed ``env.render()`` of our env at N agents."""

    def __init__(self, n: int, steps: int, warmup: int, seed: int) -> None:
        super().__init__(f"render N={n}", steps, warmup)
        self.n, self.seed = n, seed

    def build(self) -> None:
        total = self.warmup + self.steps
        self.env = marine_env.parallel_env(
            n_agents=self.n, scenario=rounds.scenario_for(self.n), current="time_varying",
            gamma=0.3, render_mode="rgb_array", max_cycles=total + 100)
        self.env.reset(seed=self.seed)
        rng = np.random.default_rng([self.seed, self.n])
        self.draws = rng.uniform(-1.0, 1.0, (total, self.n, 2)).astype(np.float32)
        self.done = 0

    def run(self, count: int, timed: bool) -> None:
        env, times = self.env, []
        for _ in range(count):
            env.step(dict(zip(env.agents, self.draws[self.done])))
            self.done += 1
            start = time.perf_counter_ns()
            frame = env.render()
            times.append((time.perf_counter_ns() - start) * 1e-9)
        rounds.check_alive(env, self.n, self.label)
        self.shape = list(frame.shape)
        if timed:
            self.add("render", times)


def main(argv: list[str] | None = None) -> int:
    p = cli.parser("bench_render", __doc__, DEFAULTS)
    args = cli.parse(p, argv, min_n=1)
    result = output.header("bench_render", __doc__.split("\n\n")[0], argv, args)
    cases = [RenderCase(n, rounds.steps_for(n, args.steps, args.min_steps), args.warmup,
                        args.seed) for n in args.n_agents]
    wall = rounds.run_interleaved(cases, args.rounds, args.seed, not args.no_progress)
    rows = []
    for case in cases:
        render = case.summary("render")
        fps = None if render["median"] is None else 1e6 / render["median"]
        rows.append({"n_agents": case.n, "frame_shape": case.shape, "frames_per_s": fps,
                     "render_us": render, **case.meta()})
    print("| N | frame | render median (ms) | p99 (ms) | frames/s |")
    print("|---|---|---|---|---|")
    for r in rows:
        st = r["render_us"]
        print(f"| {r['n_agents']} | {r['frame_shape'][1]}x{r['frame_shape'][0]} | "
              f"{st['median'] / 1e3:.2f} | {st['p99'] / 1e3:.2f} | {r['frames_per_s']:.0f} |")
    fps_n = next((r["frames_per_s"] for r in rows if r["n_agents"] == FPS_N), None)
    result.update(
        method={"total_wall_s": wall, "rounds": args.rounds},
        results=rows,
        targets={"fps": stats.target(f"frames/s at N = {FPS_N}", fps_n, FPS_TARGET, "min",
                                      "frames/s")})

    def plot():
        fig, ax = output.figure(1, (5, 4))
        ns = [r["n_agents"] for r in rows]
        ax.plot(ns, [r["frames_per_s"] for r in rows], "o-", label="env.render() (rgb_array)")
        ax.axhline(FPS_TARGET, color="0.5", ls="--", label=f"target {FPS_TARGET:g} frames/s")
        output.log_axes_vs_n(ax, ns, "frames per second", "render speed, 600 x 600 px")
        return fig

    return output.finish(args, result, plot)


if __name__ == "__main__":
    sys.exit(main())
