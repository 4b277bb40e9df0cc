"""Validated, frozen configuration of the shield: :class:`ShieldConfig` (its option groups are
in ``shields.option_groups``) and :func:`parse_options` (a CLI's ``--shield`` strings).

Equation names are the paper's labels (Garg & Panagou): ``QP gen ideal`` the QP, ``C1`` the input
bounds, ``C2`` the FxT-CLF row, ``C3``/``C4`` the barrier rows, ``eq: h rel deg 2`` the first
level ``h_bar`` of a relative-degree-2 barrier, ``Th: FxTS new`` the fixed-time convergence.
What the automatic (``None``) options become for a given env is :func:`shields.resolved.resolve`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

from marine_env.validation import check_bool, check_choice, check_positive
from shields.option_groups import (
    CLF_ROWS,
    FLAT_NAMES,
    GROUPS,
    OWN_SOLVERS,
    RETIRED,
    VIEW_BARRIERS,
    BarrierRows,
    Calibration,
    ClusterResolve,
    ElasticFallback,
    GoalRow,
    OptionGroup,
    QPWeights,
    ViewRow,
    check_solver,
)

MARGINS = ("local", "full", "paper")
FALLBACKS = ("elastic", "relaxed", "brake")
MODES = ("centralized", "decentralized")  # shields.strategies.centralized


@dataclass(frozen=True)
class ShieldConfig:
    """Options of the robust CBF-FxT-CLF QP (eq. ``QP gen ideal``, generalized).

    - ``mode``: ``"centralized"`` one joint QP over every barrier; ``"decentralized"`` one
      small QP per agent on the pairs whose ``h_bar`` can reach 0 within the step, each pair row
      split between its two agents (``shields.strategies``).
    - ``clf``: include the FxT-CLF rows (C2); ``False``: a pure safety filter (RL).
    - ``margin``, the estimation error's margins in the QP (``shields.rows.margins``):
      ``"local"`` bounds of ``h_bar``'s rise and the row's change over the whole eps-ball, the
      shift from the gradient at ``x_hat`` plus a curvature bound (the certified rows, eq. hat
      func def, lemma robust CBF, with ``l`` local); ``"full"`` the same from the speed
      cell's worst gradient (the paper's ``l eps``, binned); ``"paper"`` a heuristic: ``h_bar``
      shifted by its gradient norm at ``x_hat`` times ``eps``, no row margin, not a bound.
      ``None`` (automatic): ``"local"`` up to ``eps = 0.25``, then moving linearly to
      ``"paper"``'s rows by ``eps = 0.5`` (``shields.resolved.small_eps_share``), where the
      local bounds, the curvature term growing with ``eps^2``, leave the rows no room. The
      certificate always checks the ``local`` bounds, whatever the QP enforces.
    - ``sampled_data``: add the margin for holding the input over ``dt``.
    - ``slack_gain``: each barrier row has its own gain ``delta_k`` on ``h_bar_hat`` (C3/C4's
      ``delta_2, delta_3``); ``False``: the fixed class-K gain ``cbf_gain``.
    - ``h_bar_gain``: ``k`` in ``h_bar = L_f h + ... + k h`` (eq. h rel deg 2); ``None``: the
      scenario's.
    - ``solver``: ``"auto"`` (by the QP's size and shape, ``shields.solve.solver``),
      ``"batch"`` (the compiled block solver) or an installed qpsolvers solver;
      ``residual_tol``: the largest accepted constraint residual of its answer.
    - ``fallback`` where the QP is infeasible or its solve fails: ``"elastic"`` (rows relaxed
      where they must give, :class:`ElasticFallback`), ``"relaxed"`` (the rows without their
      margins) or ``"brake"``; braking ends every chain.
    - ``timings_in_info``: wall-clock times in ``info`` too (off: a seed replays bit for bit).
    - Groups: ``qp`` (:class:`QPWeights`), ``goal`` (:class:`GoalRow`), ``view``
      (:class:`ViewRow`), ``barrier`` (:class:`BarrierRows`), ``elastic``
      (:class:`ElasticFallback`), ``calibration`` (:class:`Calibration`), ``cluster``
      (:class:`ClusterResolve`); each takes its dataclass or a dict of its fields.

    ``ShieldConfig.from_options({"mode": "decentralized", "goal.row": "paper"})`` builds one from
    ``name``/``group.field`` keys (:func:`parse_options`'s); :meth:`as_options` is the inverse.
    """

    mode: str = "centralized"
    clf: bool = True
    margin: str | None = None
    sampled_data: bool = True
    slack_gain: bool = True
    cbf_gain: float = 1.0
    h_bar_gain: float | None = None
    solver: str = "auto"
    residual_tol: float = 1e-6
    fallback: str = "elastic"
    timings_in_info: bool = False
    qp: QPWeights = field(default_factory=QPWeights)
    goal: GoalRow = field(default_factory=GoalRow)
    view: ViewRow = field(default_factory=ViewRow)
    barrier: BarrierRows = field(default_factory=BarrierRows)
    elastic: ElasticFallback = field(default_factory=ElasticFallback)
    calibration: Calibration = field(default_factory=Calibration)
    cluster: ClusterResolve = field(default_factory=ClusterResolve)

    def __post_init__(self) -> None:
        def where(name: str) -> str:
            return f"ShieldConfig.{name}"

        check_choice(where("mode"), self.mode, MODES)
        for name in ("clf", "sampled_data", "slack_gain", "timings_in_info"):
            object.__setattr__(self, name, check_bool(where(name), getattr(self, name)))
        if self.margin is not None:
            check_choice(where("margin"), self.margin, MARGINS)
        check_choice(where("fallback"), self.fallback, FALLBACKS)
        for name in ("cbf_gain", "residual_tol"):
            object.__setattr__(self, name, check_positive(where(name), getattr(self, name)))
        if self.h_bar_gain is not None:
            object.__setattr__(self, "h_bar_gain", check_positive(where("h_bar_gain"),
                                                                  self.h_bar_gain))
        check_solver(where("solver"), self.solver)
        for name, cls in GROUPS.items():
            value = getattr(self, name)
            if isinstance(value, dict):
                unknown = sorted(set(value) - {f.name for f in fields(cls)})
                if unknown:
                    raise ValueError(f"ShieldConfig.{name}={value!r}: unknown field(s) {unknown}; "
                                     f"expected {_field_names(cls)}")
                value = cls(**value)
                object.__setattr__(self, name, value)
            if not isinstance(value, cls):
                raise ValueError(f"ShieldConfig.{name}={value!r}: expected a {cls.__name__} or "
                                 f"a dict of its fields {_field_names(cls)}")

    def as_options(self) -> dict:
        """Every option as ``{name or "group.field": value}`` (JSON-ready; the inverse of
        :meth:`from_options`)."""
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in GROUPS:
                out.update({f"{f.name}.{g.name}": _json_value(getattr(value, g.name))
                            for g in fields(value)})
            else:
                out[f.name] = value
        return out

    @classmethod
    def given(cls, config: ShieldConfig | None, options: dict, where: str) -> ShieldConfig:
        """A wrapper's options, given either as ``config`` or as keyword ``options``
        (:meth:`from_options`); ``where`` names the wrapper in the errors."""
        if config is not None and not isinstance(config, cls):
            raise TypeError(f"{where}(config={config!r}): expected a ShieldConfig or None")
        if config is not None and options:
            raise TypeError(f"{where}: pass either config or options, not both ({options})")
        return config if config is not None else cls.from_options(options)

    @classmethod
    def from_options(cls, options: dict | None = None) -> ShieldConfig:
        """The config of ``options``: keys ``name`` (a top-level field; a group's takes its
        dataclass or a dict), ``"group.field"``, or, as stored runs from before the grouping
        wrote them, a group field's flat name (``"view_decel"``; :data:`FLAT_NAMES`), where the
        retired options (:data:`RETIRED`) are dropped."""
        top, groups = {}, {}
        for key, value in (options or {}).items():
            if not isinstance(key, str):
                raise ValueError(f"shield option {key!r}: expected a name string")
            if key in RETIRED:
                continue
            if key in FLAT_NAMES:
                key = ".".join(FLAT_NAMES[key])
            group, dot, name = key.partition(".")
            if dot:
                if group not in GROUPS or name not in {f.name for f in fields(GROUPS[group])}:
                    raise ValueError(f"shield option {key!r}: {_unknown(key)}")
                groups.setdefault(group, {})[name] = value
            elif key in GROUPS and isinstance(value, dict):
                groups.setdefault(key, {}).update(value)
            elif key in {f.name for f in fields(cls)}:
                top[key] = value
            else:
                raise ValueError(f"shield option {key!r}: {_unknown(key)}")
        for group, values in groups.items():
            base = top.pop(group, None)
            if isinstance(base, OptionGroup):
                values = {**{f.name: getattr(base, f.name) for f in fields(base)}, **values}
            top[group] = values
        return cls(**top)


def _json_value(value):
    return list(value) if isinstance(value, tuple) else value


def _field_names(cls) -> list[str]:
    return [f.name for f in fields(cls)]


def _top_names() -> list[str]:
    return [f.name for f in fields(ShieldConfig) if f.name not in GROUPS]


def _unknown(key: str) -> str:
    """The error text of an unknown option name ``key``, with where a moved one went."""
    group, dot, name = key.partition(".")
    if dot and group in GROUPS:
        return f"{GROUPS[group].__name__} has no field {name!r}; expected one of " \
               f"{_field_names(GROUPS[group])}"
    if key in FLAT_NAMES:
        return f"it moved to {'.'.join(FLAT_NAMES[key])}"
    if key in RETIRED:
        return "it was removed (an experiment's option)"
    return (f"expected a ShieldConfig option name ({', '.join(_top_names())}) or "
            f"group.field with group in ({', '.join(GROUPS)})")


def _option_kinds(key: str) -> set[str]:
    group, dot, name = key.partition(".")
    cls, name = (GROUPS[group], name) if dot else (ShieldConfig, key)
    annotation = {f.name: f.type for f in fields(cls)}[name]
    return {k.strip() for k in str(annotation).split("|")}


def parse_options(items: list[str]) -> dict:
    """``["name=value", "group.field=value", ...]`` (a CLI's ``--shield`` strings) -> options
    for :meth:`ShieldConfig.from_options`, keyed as written, each value read as its field's
    annotated type (bool: true/false; ``none`` where the field takes None; a tuple: numbers
    separated by commas); validated by building the config."""
    out = {}
    for item in items:
        key, sep, text = item.partition("=")
        group, dot, name = key.partition(".")
        known = (group in GROUPS and name in _field_names(GROUPS[group])) if dot else \
            key in _top_names()
        if not sep:
            raise ValueError(f"shield option {item!r}: expected name=value or group.field=value")
        if not known:
            raise ValueError(f"shield option {item!r}: {_unknown(key)}")
        kinds = _option_kinds(key)
        if "None" in kinds and text.lower() == "none":
            out[key] = None
        elif "bool" in kinds:
            if text.lower() not in ("true", "false"):
                raise ValueError(f"shield option {item!r}: expected true or false"
                                 + (" or none" if "None" in kinds else ""))
            out[key] = text.lower() == "true"
        elif kinds & {"int", "float", "tuple"}:
            try:
                if "tuple" in kinds:
                    out[key] = tuple(float(t) for t in text.split(","))
                else:
                    out[key] = int(text) if "float" not in kinds else float(text)
            except ValueError:
                kind = "numbers separated by commas" if "tuple" in kinds else (
                    "an integer" if "float" not in kinds else "a number")
                raise ValueError(f"shield option {item!r}: expected {kind}") from None
        else:
            out[key] = text
    try:
        ShieldConfig.from_options(out)  # the config's own checks and messages
    except ValueError as err:
        raise ValueError(f"shield options {items}: {err}") from None
    return out


__all__ = ["CLF_ROWS", "FALLBACKS", "FLAT_NAMES", "GROUPS", "MARGINS", "MODES", "OWN_SOLVERS",
           "RETIRED", "VIEW_BARRIERS", "BarrierRows", "Calibration", "ClusterResolve",
           "ElasticFallback", "GoalRow", "QPWeights", "ShieldConfig", "ViewRow", "parse_options"]
