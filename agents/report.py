"""The results page: markdown tables from the result JSON the scripts write, each with the
command that reproduces it, and their figures copied beside the page.

:func:`write_page` looks under a results folder for every file of :data:`SOURCES` (the baseline's
``summary.json``, ``adversarial.json``, ``eval.json`` and the benchmarks' ``bench_*.json``),
renders one section per file found (its folder's name in the title) and lists, for each kind
found nowhere, the command that writes it. Figures (PNG) are copied into a figures folder
(a palette PNG, at most ``max_width`` pixels wide, when Pillow can) and linked from the page.
Paths on the page are relative: to the page for the figures, as given for the results folder.
"""

from __future__ import annotations

import json
import shlex
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from agents.text_table import shares_text

#: The cases of the paper's case study (``agents.case_study.CASES``), as its figures label them.
CASE_LABELS = {"nominal": "nominal", "see": "SEE", "see_ad": "SEE + AD"}
BASELINE_FIGURES = ("paths.png", "V_M.png", "h_M.png", "tau_u.png", "tau_r.png")
EVAL_FIGURES = ("eval_reach.png", "learning_curves.png", "reach_vs_violations.png")
VERDICT = {True: "PASS", False: "FAIL", None: "n/a"}


@dataclass(frozen=True)
class Section:
    """One result file on the page: the command that writes it, a markdown body and the
    figures (source paths) shown under it."""

    command: str
    body: list[str]
    figures: list[Path] = field(default_factory=list)


@dataclass(frozen=True)
class Source:
    """A kind of result file: the name it is written under (a glob pattern), what the page
    calls it, the command that writes it (``{out}``: its folder), which files of that name
    are of this kind, and how one is rendered: ``render(data, folder, out) -> Section``."""

    pattern: str
    title: str
    command: str
    render: Callable[[object, Path, str], Section]
    accepts: Callable[[object], bool] = lambda data: True


def _num(value, spec: str = ".3f") -> str:
    return "-" if value is None else format(value, spec)


def _pct(value, spec: str = ".1%") -> str:
    return "-" if value is None else format(value, spec)


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(cell) for cell in row) + " |" for row in rows]
    return lines


def _with_out(argv: list[str], out: str) -> list[str]:
    """``argv`` with its ``--out`` value replaced by ``out`` (added where missing)."""
    argv = list(argv)
    for i, arg in enumerate(argv):
        if arg == "--out" and i + 1 < len(argv):
            argv[i + 1] = out
            return argv
        if arg.startswith("--out="):
            argv[i] = f"--out={out}"
            return argv
    return [*argv, "--out", out]


def _command(module: str, argv: list[str]) -> str:
    return shlex.join(["python", "-m", module, *argv])


# -- the kinds of results -----------------------------------------------------------------------
def _is_baseline(data) -> bool:
    return isinstance(data, dict) and bool(data) and set(data) <= set(CASE_LABELS) and all(
        isinstance(v, dict) and "max_true_barrier" in v for v in data.values())


def baseline_argv(data: dict, out: str) -> list[str]:
    """The ``scripts.baseline`` arguments of ``data``, rebuilt from the options each case
    records (the seed is not recorded: the default)."""
    argv = ["--out", out]
    if set(data) != set(CASE_LABELS):
        argv += ["--case", *data]
    shield = next(iter(data.values())).get("shield", {})
    if not shield.get("clf", True):
        argv += ["--policy", "approach"]
    if "see_ad" in data and data["see_ad"].get("gamma") not in (None, 0.5):
        argv += ["--gamma", format(data["see_ad"]["gamma"], "g")]
    if shield.get("clf_row", "sampled") != "sampled":
        argv += ["--clf-row", shield["clf_row"]]
    if "pair_lead" in shield.get("automatic", ()):
        argv += ["--pair-lead", "-1"]  # the shield's own choice
    elif shield.get("pair_lead", 0.0) != 0.0:
        argv += ["--pair-lead", format(shield["pair_lead"], "g")]
    return argv


def render_baseline(data: dict, folder: Path, out: str) -> Section:
    """``scripts.baseline``'s ``summary.json``: one row per case."""
    rows = []
    for case, entry in data.items():
        kinds = entry.get("max_true_barrier_by_kind", {})
        times = [t for t in entry.get("goal_reach_time", {}).values()]
        reached = sum(t is not None and t <= entry["t_bar"] for t in times)
        last = max((t for t in times if t is not None), default=None)
        rows.append([
            CASE_LABELS.get(case, case), _num(entry.get("gamma"), "g"), _num(entry.get("eps"), "g"),
            _num(entry["max_true_barrier"]),
            " / ".join(_num(kinds.get(k), ".2f") for k in ("h_ij", "h_R", "h_phi")),
            _num(entry.get("min_distance"), ".2f"), f"{reached} / {len(times)}",
            _num(last, ".1f"), str(entry.get("fallbacks", "-")), str(entry.get("qp_failures", "-")),
            _pct(entry.get("fraction_certified")), _pct(entry.get("chatter"))])
    first = next(iter(data.values()))
    argv = baseline_argv(data, out)
    proposal = ("the approach planner in front of the shield's barrier rows"
                if "approach" in argv else "the shield with a zero proposal (the min-norm QP)")
    body = [f"The paper's cases on the `paper` scenario (four vessels on crossing lanes; the "
            f"geometry is ours, the paper gives none), {proposal}, {first.get('steps', '?')} "
            f"steps of {first['shield'].get('dt', '?')} s, `T_bar` = "
            f"{_num(first.get('t_bar'), 'g')} s; SEE: the state-estimation error, AD: the "
            "additive disturbance (a time-varying current). Worst true `h` over every sub-step "
            "(safe: `<= 0`); `h_ij / h_R / h_phi`: each family's worst.", ""]
    body += _table(["case", "gamma", "eps", "worst true h", "h_ij / h_R / h_phi",
                    "min distance (m)", "in goal set by T_bar", "last entry (s)",
                    "steps with a fallback", "QP failures", "agent-steps certified",
                    "chatter"], rows)
    return Section(_command("scripts.baseline", argv), body,
                   [folder / name for name in BASELINE_FIGURES])


def _is_adversarial(data) -> bool:
    return isinstance(data, list) and bool(data) and all(
        isinstance(c, dict) and "violating_episodes" in c for c in data)


def _unique(values) -> list:
    return list(dict.fromkeys(values))


def adversarial_argv(cells: list[dict], out: str) -> list[str]:
    """The ``scripts.adversarial`` arguments of ``cells``, rebuilt from what they record (the
    episode length only where every episode had the same one; ``--start-gap robust`` where
    the cells' start gaps differ)."""
    first = cells[0]
    argv = ["--out", out]
    for flag, key in (("--policy", "policy"), ("--mode", "mode"), ("--gamma", "gamma"),
                      ("--eps", "eps")):
        argv += [flag, *(format(v, "g") if isinstance(v, float) else str(v)
                         for v in _unique(c[key] for c in cells))]
    argv += ["--current", first["current"], "--noise", first["noise"],
             "--episodes", str(first["episodes"]), "--scenario", first["scenario"]]
    episodes = first.get("per_episode") or []
    if episodes:
        argv += ["--seed", str(episodes[0]["seed"]), "--n-agents", str(episodes[0]["n_agents"])]
        steps = {e["steps"] for c in cells for e in c.get("per_episode", [])}
        dt = first.get("shield", {}).get("dt")
        if len(steps) == 1 and dt:
            argv += ["--max-time", format(steps.pop() * dt, ".6g")]
    if not first.get("clf", True):
        argv.append("--no-clf")
    shield = first.get("shield", {})
    if shield.get("margin", "local") != "local":
        argv += ["--margin", shield["margin"]]
    if shield.get("fallback", "elastic") != "elastic":
        argv += ["--fallback", shield["fallback"]]
    gaps = _unique(c.get("start_gap") for c in cells)
    if gaps != [None]:
        argv += ["--start-gap", format(gaps[0], "g") if len(gaps) == 1 else "robust"]
    return argv


def render_adversarial(cells: list[dict], folder: Path, out: str) -> Section:
    """``scripts.adversarial``'s ``adversarial.json``: one row per cell."""
    rows = [[c.get("mode", "-"), c["policy"], "CLF" if c.get("clf", True) else "filter",
             _num(c["gamma"], "g"), _num(c["eps"], "g"),
             f"{c['violating_episodes']} / {c['episodes']}", str(c.get("unflagged_violations")),
             _num(c.get("worst_true_h")), _pct(c.get("fallback_rate"), ".2%"),
             _pct(c.get("certified_fraction")), shares_text(c.get("safety_shares")) or "-",
             _pct(c.get("reach_rate")), _pct(c.get("chatter_rate"), ".2%"),
             _num(c.get("mean_intervention"))]
            for c in cells]
    first = cells[0]
    body = [f"Scenario `{first['scenario']}`, current `{first['current']}`, noise "
            f"`{first['noise']}`, {first['episodes']} episodes per cell on held-out seeds; true "
            "state at every sub-step. Unflagged: violations on a step the shield certified.", ""]
    body += _table(["mode", "policy", "shield", "gamma", "eps", "violating episodes",
                    "unflagged", "worst true h", "fallback (agent-steps)", "certified",
                    "safety % (certified/robust/recovering/relaxed/braking)", "reach by T_bar",
                    "chatter", "mean intervention"], rows)
    return Section(_command("scripts.adversarial", adversarial_argv(cells, out)), body)


def _is_eval(data) -> bool:
    return isinstance(data, dict) and "rows" in data and "argv" in data


def render_eval(data: dict, folder: Path, out: str) -> Section:
    """``scripts.evaluate``'s ``eval.json``: one row per policy and mode."""
    rows = []
    for row in data["rows"]:
        s = row["summary"]
        rows.append([row["label"], row["mode"], str(s["episodes"]), _num(s["reach"]),
                     _num(s["all_in"], ".2f"), f"{s['episodes_with_violation']}",
                     str(s["unsafe_agent_steps"]), _num(s["worst_h"]),
                     _pct(s["fallback_frac"], ".2%"), _num(s.get("intervention_mean")),
                     _num(s.get("env_return"), ".2f")])
    env = data["rows"][0].get("env", {}) if data["rows"] else {}
    setting = ", ".join(f"{k} {v}" for k, v in env.items())
    body = [f"Held-out seeds from {data['seeds'][0]} on ({setting}); true state at every "
            "sub-step. Reach: the fraction of agents in their goal set by `T_bar`.", ""]
    body += _table(["policy", "mode", "episodes", "reach", "all in", "violating episodes",
                    "violating agent-steps", "worst true h", "fallback (agent-steps)",
                    "mean intervention", "return"], rows)
    return Section(_command("scripts.evaluate", _with_out(data["argv"], out)), body,
                   [folder / name for name in EVAL_FIGURES])


def _is_bench(data) -> bool:
    return isinstance(data, dict) and "benchmark" in data and "targets" in data


def render_bench(data: dict, folder: Path, out: str) -> Section:
    """A benchmark's ``bench_*.json`` (``agents.bench.output``): its targets, judged."""
    rows = [[t["label"], "n/a" if t["value"] is None else
             f"{t['value']:.2f}{'x' if t['unit'] == 'x' else ' ' + t['unit']}", VERDICT[t["pass"]]]
            for t in data["targets"].values()]
    machine = data.get("machine", {})
    body = [f"{data.get('description', '').rstrip('.')}. Timed on "
            f"{machine.get('cpu_count', '?')} CPUs, Python {machine.get('python', '?')}; "
            "wall times depend on the machine.", ""]
    body += _table(["target", "measured", "verdict"], rows) if rows else [
        "This benchmark judges no targets; its figure shows the timings."]
    command = data.get("command", ["python", "-m", f"scripts.{data['benchmark']}"])
    return Section(shlex.join(command[:3] + _with_out(command[3:], out)), body,
                   [folder / f"{data['benchmark']}.png"])


def _bench(name: str, title: str, command: str) -> Source:
    return Source(f"{name}.json", f"Benchmark: {title}", command, render_bench,
                  lambda data: _is_bench(data) and data["benchmark"] == name)


#: Every kind of result the page shows, in page order.
SOURCES = (
    Source("summary.json", "The paper's case study (pure QP)",
           "python -m scripts.baseline --out {out}/baseline", render_baseline, _is_baseline),
    Source("adversarial.json", "Safety Monte-Carlo",
           "python -m scripts.adversarial --out {out}/adversarial", render_adversarial,
           _is_adversarial),
    Source("eval.json", "Held-out evaluation of trained policies",
           "python -m scripts.evaluate --model agents/pretrained/ppo_shielded.zip --nominal "
           "--out {out}/eval", render_eval, _is_eval),
    _bench("bench_env", "the env's step", "python -m scripts.bench_env --out {out}/bench_env"),
    _bench("bench_shield", "the shielded step",
           "python -m scripts.bench_shield --out {out}/bench_shield"),
    _bench("bench_shield_modes", "the two strategies against N",
           "python -m scripts.bench_shield --mode centralized decentralized --n-agents 16 64 256 "
           "--out {out}/bench_modes"),
    _bench("bench_solvers", "the solvers by QP size",
           "python -m scripts.bench_solvers --out {out}/bench_solvers"),
    _bench("bench_cluster", "the decentralized re-solve",
           "python -m scripts.bench_cluster --out {out}/bench_cluster"),
    _bench("bench_render", "rendering", "python -m scripts.bench_render --out {out}/bench_render"),
)


def find(results: Path) -> list[tuple[Source, Path, object]]:
    """Every result file of :data:`SOURCES` under ``results``, with its data, in page order
    (then by path); files that do not parse or are of another kind are skipped."""
    found = []
    for source in SOURCES:
        for path in sorted(results.rglob(source.pattern)):
            try:
                data = json.loads(path.read_text())
            except (OSError, ValueError):
                continue
            if source.accepts(data):
                found.append((source, path, data))
    return found


def copy_figure(src: Path, dst: Path, max_width: int = 900) -> Path:
    """Copy the PNG ``src`` to ``dst``: as a 256-colour palette PNG at most ``max_width``
    pixels wide where Pillow is installed, else as it is."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        from PIL import Image
    except ImportError:  # pillow comes with matplotlib; without it the file is copied as is
        shutil.copyfile(src, dst)
        return dst
    with Image.open(src) as image:
        image = image.convert("RGB")
        if image.width > max_width:
            height = round(image.height * max_width / image.width)
            image = image.resize((max_width, height), Image.Resampling.LANCZOS)
        image.quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(dst, optimize=True)
    return dst


def _display(path: Path, results: Path, shown: str) -> str:
    """``path`` (under ``results``) as the page shows it: under ``shown``, posix."""
    rel = path.relative_to(results)
    return (Path(shown) / rel).as_posix() if rel.parts else Path(shown).as_posix()


def render_page(results: Path, page: Path, figures: Path, shown: str | None = None,
                max_width: int = 900, command: str | None = None) -> str:
    """The markdown of the results page (figures copied into ``figures``, linked relative to
    ``page``); ``shown``: how the page names the results folder (default: as given)."""
    shown = results.as_posix() if shown is None else shown
    found = find(results)
    lines = ["# Results", "",
             "Every table below is read from the JSON a script wrote, and under each is the "
             "command that writes it again. Safety is judged on the true state at every "
             "integration sub-step, never on the estimate.", ""]
    if command:
        lines += [f"This page is generated: `{command}`.", ""]
    for source, path, data in found:
        folder = path.parent
        out = _display(folder, results, shown)
        section = source.render(data, folder, out)
        title = source.title if folder == results else f"{source.title}: `{out}`"
        lines += [f"## {title}", "", *section.body, "",
                  f"Reproduce: `{section.command}`", ""]
        slug = "-".join(folder.relative_to(results).parts) or "results"
        for src in section.figures:
            if src.is_file():
                dst = copy_figure(src, figures / slug / src.name, max_width)
                link = Path(_relative(dst, page.parent)).as_posix()
                lines += [f"![{src.stem}]({link})", ""]
    missing = [s for s in SOURCES if not any(f[0] is s for f in found)]
    if missing:
        lines += ["## Not run here", ""]
        lines += [f"- {s.title}: `{s.command.format(out=shown)}`" for s in missing]
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def _relative(path: Path, start: Path) -> str:
    import os

    return os.path.relpath(path.resolve(), start.resolve())


def write_page(results: Path, page: Path, figures: Path | None = None, max_width: int = 900,
               command: str | None = None) -> Path:
    """Write the results page ``page`` (figures under ``figures``, default ``figures/`` beside
    the page) from the result files under ``results``; returns ``page``."""
    results, page = Path(results), Path(page)
    if not results.is_dir():
        raise FileNotFoundError(f"results={str(results)!r}: no such folder (run "
                                f"`python -m scripts.baseline --out {results}/baseline` first)")
    figures = page.parent / "figures" if figures is None else Path(figures)
    page.parent.mkdir(parents=True, exist_ok=True)
    page.write_text(render_page(results, page, figures, max_width=max_width, command=command))
    return page
