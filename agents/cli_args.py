"""The command line's shared flags: one definition per concept, for every script in ``scripts/``.

A concept has one flag name everywhere (:data:`FLAGS`); a command picks its default and whether
the flag takes one value or several (``many=True``: ``--gamma 0 0.5``, one cell per value). Flag
names are singular. Every option's help ends with its default (:class:`HelpFormatter`); an
option whose default is decided later says so in its help, ``(default: ...)`` in words.

    p = cli_args.parser("adversarial", __doc__)            # --out results/adversarial
    cli_args.add(p, "seed", 20000)
    cli_args.add(p, "gamma", [0.5], many=True)
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from agents.case_study import CASES
from marine_env.disturbances import CURRENTS, NOISES
from marine_env.scenarios import SCENARIOS
from shields.config import CLF_ROWS, MODES


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """The description as written; each option's help ends with ``(default: VALUE)``, a list
    shown as its values (a flag that takes no value shows none)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        plain = action.nargs == 0 and not isinstance(action, argparse.BooleanOptionalAction)
        if plain or "(default:" in text or action.default is argparse.SUPPRESS:
            return text
        shown = action.default
        if isinstance(shown, (list, tuple)):
            shown = " ".join(map(str, shown)) or "none"
        return f"{text} (default: {str(shown).replace('%', '%%')})"


def existing(kind: str, what: str) -> Callable[[str], Path]:
    """An argparse ``type``: the path, which must be an existing ``kind`` ("file" or "folder");
    the error names the value and ``what`` was expected."""
    check = Path.is_dir if kind == "folder" else Path.is_file

    def path(text: str) -> Path:
        if not check(Path(text)):
            raise argparse.ArgumentTypeError(f"{text!r} is not an existing {kind} (expected "
                                             f"{what})")
        return Path(text)

    return path


@dataclass(frozen=True)
class Flag:
    """One concept's flag: its help, value type, choices and metavar, or ``action``."""

    help: str
    type: Callable | None = None
    choices: tuple | None = None
    metavar: str | None = None
    action: str | None = None


FLAGS = {
    "out": Flag("output folder", Path),
    "no-progress": Flag("no progress bars", action="store_true"),
    "quick": Flag("smoke run: a few short episodes", action="store_true"),
    "seed": Flag("first seed: episode k of a setting runs reset(seed=SEED + k)", int),
    "episodes": Flag("episodes per setting, on seeds SEED, SEED + 1, ...", int),
    "n-agents": Flag("agents N per scenario", int),
    "scenario": Flag("scenario (random: a new one per seed; paper: the paper's case study)",
                     choices=tuple(SCENARIOS)),
    "max-time": Flag("episode length, s", float),
    "current": Flag("current model", choices=CURRENTS),
    "gamma": Flag("current bound |w| <= gamma, m/s (0: no current)", float),
    "noise": Flag("estimation-noise model", choices=NOISES),
    "eps": Flag("estimation error bound |n_i| <= eps (0: no noise)", float),
    "policy": Flag("proposal policy"),
    "model": Flag("saved SB3 model zip (agents.rl.sb3.save_model)",
                  existing("file", "an SB3 model zip"), metavar="ZIP"),
    "mode": Flag("shield strategy (ShieldConfig.mode)", choices=MODES),
    "shield": Flag("shield variant to run"),
    "shield-option": Flag("ShieldConfig option for every episode, e.g. goal.mu=3 or clf=false",
                          metavar="NAME=VALUE"),
    "case": Flag("case of the paper's study: nominal, see (eps = 0.5), see_ad (eps = gamma = 0.5, "
                 "time-varying current)", choices=tuple(CASES), metavar="CASE"),
    "clf-row": Flag("form of the CLF row (ShieldConfig.goal.row)", choices=CLF_ROWS),
}


def add(p: argparse.ArgumentParser, name: str, default=None, *, many: bool = False,
        note: str | None = None, help: str | None = None, **overrides) -> argparse.Action:
    """Add the flag of concept ``name`` (:data:`FLAGS`) to ``p`` with the command's ``default``;
    ``many``: one or more values; ``note`` is appended to the concept's help, ``help`` replaces
    it; ``overrides`` (``choices``, ``type``, ...) replace the concept's."""
    flag = FLAGS[name]
    text = (help or flag.help) + (" (one or more)" if many else "")
    if note:
        text += (" " if note.startswith("(") else "; ") + note
    if flag.action is not None:
        return p.add_argument(f"--{name}", action=flag.action, help=text)
    kwargs = {"type": flag.type, "choices": flag.choices, "metavar": flag.metavar, **overrides}
    if kwargs["choices"] is not None and kwargs["metavar"] is None:  # the choices in the help
        kwargs["metavar"] = name.upper().replace("-", "_")
        text = text.replace(flag.help, f"{flag.help} ({', '.join(kwargs['choices'])})", 1)
    if many:
        kwargs["nargs"] = "+"
        default = default if default is None or isinstance(default, str) else list(default)
    return p.add_argument(f"--{name}", default=default, help=text,
                          **{k: v for k, v in kwargs.items() if v is not None})


def add_env(p: argparse.ArgumentParser) -> None:
    """The env flags of a command that runs one env configuration: ``--n-agents`` (4),
    ``--scenario`` (random), ``--current``/``--noise`` (none), ``--gamma``/``--eps`` (0),
    ``--max-time`` (the env's)."""
    add(p, "n-agents", 4)
    add(p, "scenario", "random")
    add(p, "current", "none")
    add(p, "gamma", 0.0)
    add(p, "noise", "none")
    add(p, "eps", 0.0)
    add(p, "max-time", help="episode length, s (default: the env's, T_bar + 10)")


def prog(name: str) -> str:
    """The program name in a command's help: ``marine-shield COMMAND`` when run from there
    (``scripts.cli`` sets ``sys.argv[0]``), else ``python -m scripts.NAME``."""
    return sys.argv[0] if sys.argv[0].startswith("marine-shield") else f"python -m scripts.{name}"


def parser(name: str, doc: str, out: str | None = None,
           progress: str | None = None) -> argparse.ArgumentParser:
    """A command's parser: its docstring's first paragraph as the description, options with
    their defaults, ``--out`` (default ``results/NAME``, or ``out``) and ``--no-progress``
    (``progress``: its help, if more than the bars)."""
    p = argparse.ArgumentParser(prog=prog(name), description=doc.split("\n\n")[0],
                                formatter_class=HelpFormatter)
    add(p, "out", Path(out or f"results/{name}"))
    add(p, "no-progress", help=progress)
    return p
