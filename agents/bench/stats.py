"""Statistics and targets of the benchmark scripts: per-step summaries in us, ratios, targets
judged PASS / FAIL / n/a, and their printout."""

from __future__ import annotations

import numpy as np

VERDICT = {True: "PASS", False: "FAIL", None: "n/a"}


def summary(seconds) -> dict:
    """median, p99 and more of the finite values of ``seconds``, in us."""
    t = np.asarray(seconds, dtype=float) * 1e6
    t = t[np.isfinite(t)]
    if t.size == 0:
        return {"n": 0, "median": None, "p99": None}
    return {"n": int(t.size), "median": float(np.median(t)), "p99": float(np.percentile(t, 99)),
            "p90": float(np.percentile(t, 90)), "mean": float(t.mean()), "min": float(t.min()),
            "max": float(t.max())}


def ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or not b else float(a / b)


def target(name: str, value: float | None, bound: float, kind: str, unit: str = "x") -> dict:
    """A target ``value <= bound`` (``kind="max"``) or ``value >= bound`` (``"min"``)."""
    ok = None if value is None else bool(value <= bound if kind == "max" else value >= bound)
    unit = unit if unit == "x" else f" {unit}"
    label = f"{name} {'<=' if kind == 'max' else '>='} {bound:g}{unit}"
    return {"label": label, "value": value, f"target_{kind}": bound, "unit": unit.strip(),
            "pass": ok}


def all_pass(targets: dict) -> bool:
    """False when any target FAILs, else True; a target that could not be judged (n/a, e.g.
    its reference was not run) neither passes nor fails and is listed by :func:`not_judged`."""
    return not any(t["pass"] is False for t in targets.values())


def not_judged(targets: dict) -> list[str]:
    """Labels of the targets that could not be judged (value n/a)."""
    return [t["label"] for t in targets.values() if t["pass"] is None]


def print_targets(targets: dict) -> None:
    for t in targets.values():
        unit = t["unit"] if t["unit"] == "x" else f" {t['unit']}"
        value = "n/a" if t["value"] is None else f"{t['value']:.2f}{unit}"
        print(f"  [{VERDICT[t['pass']]}] {t['label']}: {value}")
    na = not_judged(targets)
    print(f"  all judged targets: {VERDICT[all_pass(targets)]}"
          + (f" ({len(na)} n/a, not judged)" if na else ""))


def fmt(x: float | None, spec: str = ".0f") -> str:
    return "-" if x is None else format(x, spec)
