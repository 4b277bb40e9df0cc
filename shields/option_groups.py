"""The option groups of :class:`shields.config.ShieldConfig`, each a frozen dataclass that
rejects a bad value by name (``ShieldConfig.group.field=value: expected ...``): the QP's weights
(``qp``), the goal row (``goal``), the view row (``view``), the barrier rows' shape
(``barrier``), the elastic fallback (``elastic``), the calibration (``calibration``) and the
decentralized mode's cluster re-solve (``cluster``).

Equation names are the paper's labels (Garg & Panagou): ``QP gen ideal`` the QP, ``C2`` the
FxT-CLF row, ``C3``/``C4`` the barrier rows, ``eq: h rel deg 2`` the first level ``h_bar`` of a
relative-degree-2 barrier, ``Th: FxTS new`` the fixed-time convergence.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import qpsolvers

from marine_env.validation import (
    check_bool,
    check_choice,
    check_int,
    check_number,
    check_positive,
    is_real,
)

CLF_ROWS = ("paper", "sampled")
VIEW_BARRIERS = ("braking", "paper")
OWN_SOLVERS = ("auto", "batch")  # shields.solve.solver.resolve_solver, shields.solve.batch_qp


def check_solver(where: str, value) -> str:
    """``value`` where it names a solver: ``"auto"``, ``"batch"`` or an installed qpsolvers
    one."""
    if not isinstance(value, str) or (value not in OWN_SOLVERS
                                      and value not in qpsolvers.available_solvers):
        raise ValueError(f"{where}={value!r}: expected one of {OWN_SOLVERS} or the installed "
                         f"solvers {sorted(qpsolvers.available_solvers)}")
    return value


class OptionGroup:
    """A frozen option group: ``NAME`` its field in :class:`ShieldConfig`, ``FLAT`` the flat
    name of each of its fields (as :class:`shields.resolved.ResolvedShield` and the filter core
    call them)."""

    NAME: ClassVar[str] = ""
    FLAT: ClassVar[dict[str, str]] = {}

    def _set(self, name: str, value) -> None:
        object.__setattr__(self, name, value)

    def _where(self, name: str) -> str:
        return f"ShieldConfig.{self.NAME}.{name}"


@dataclass(frozen=True)
class QPWeights(OptionGroup):
    """The QP's cost (eq. ``QP gen ideal``, on the normalized action ``a = tau / tau_max``)
    ``1/2 action_weight |a - a_prop|^2 + 1/2 clf_slack_weight delta_1^2 + clf_slack_linear
    delta_1 + sum_k 1/2 cbf_slack_weight delta_k^2``, and the bounds of the slack gains
    ``delta_k`` (the paper's ``delta_2, delta_3`` multiplying ``h_bar_hat`` in C3/C4):
    ``delta_k <= gain_max_dt / dt`` (the decay ``1 - delta_k dt`` of a held step stays
    non-negative), ``delta_k >= recovery_gain`` where ``h_bar_hat > 0`` (pulled back into the
    set; 0: off)."""

    NAME: ClassVar[str] = "qp"
    FLAT: ClassVar[dict[str, str]] = {n: n for n in (
        "action_weight", "clf_slack_weight", "clf_slack_linear", "cbf_slack_weight",
        "gain_max_dt", "recovery_gain")}

    action_weight: float = 1.0
    clf_slack_weight: float = 100.0
    clf_slack_linear: float = 10.0
    cbf_slack_weight: float = 0.1
    gain_max_dt: float = 1.0
    recovery_gain: float = 1.0

    def __post_init__(self) -> None:
        for name in ("action_weight", "clf_slack_weight", "cbf_slack_weight", "gain_max_dt"):
            self._set(name, check_positive(self._where(name), getattr(self, name)))
        for name in ("clf_slack_linear", "recovery_gain"):
            self._set(name, check_positive(self._where(name), getattr(self, name),
                                           allow_zero=True))


@dataclass(frozen=True)
class GoalRow(OptionGroup):
    """The robust FxT-CLF row (C2; ``shields.rows.clf``). ``mu > 1`` sets the fixed-time
    exponents ``gamma_1,2 = 1 -+ 1/mu`` and gains ``alpha_1 = alpha_2 = mu pi / (2 T_bar)``
    (Th: FxTS new). ``row``: ``"paper"`` the continuous-time row, linear in ``tau``;
    ``"sampled"`` asks C2's decrease of ``V`` over ``horizon`` seconds with the input held
    (``None``: the env's ``dt``), its quadratic term carried into the QP by ``grid`` tangent
    points per input channel plus the deadbeat one; ``None``: by the declared ``eps`` and the
    mode (:func:`shields.resolved.resolve`)."""

    NAME: ClassVar[str] = "goal"
    FLAT: ClassVar[dict[str, str]] = {"mu": "mu", "row": "clf_row", "horizon": "clf_horizon",
                                      "grid": "clf_grid"}

    mu: float = 2.0
    row: str | None = None
    horizon: float | None = 4.0
    grid: int = 5

    def __post_init__(self) -> None:
        self._set("mu", check_number(self._where("mu"), self.mu, 1.0, low_open=True,
                                     expected="a finite number mu > 1 (paper, Lemma 2)"))
        if self.row is not None:
            check_choice(self._where("row"), self.row, CLF_ROWS)
        if self.horizon is not None:
            self._set("horizon", check_positive(self._where("horizon"), self.horizon))
        self._set("grid", check_int(self._where("grid"), self.grid, 2))


@dataclass(frozen=True)
class ViewRow(OptionGroup):
    """The view barrier ``h_phi``'s first level (``shields.rows.rd2``). ``barrier``:
    ``"braking"`` ``h_bar = phi(e_stop) - phi(alpha_eff)`` on the heading error ``e_stop`` at
    which the vessel would stop turning under a yaw deceleration of ``decel`` times
    ``tau_r_max / m33`` (viable under the input bound); ``"paper"`` ``L_f h + ... + k h`` as for
    the other barriers (eq. h rel deg 2). ``munk`` (braking only): the deceleration falls with
    the Munk moment ``(m11 - m22) u v`` it may work against, so the row sees ``tau_u``;
    ``None``: by the declared ``eps`` (:func:`shields.resolved.resolve`)."""

    NAME: ClassVar[str] = "view"
    FLAT: ClassVar[dict[str, str]] = {"barrier": "view_barrier", "decel": "view_decel",
                                      "munk": "view_munk"}

    barrier: str = "braking"
    decel: float = 0.9
    munk: bool | None = False

    def __post_init__(self) -> None:
        check_choice(self._where("barrier"), self.barrier, VIEW_BARRIERS)
        self._set("decel", check_number(
            self._where("decel"), self.decel, 0.0, 1.0, low_open=True,
            expected="a fraction in (0, 1] of the largest yaw acceleration tau_r_max / m33"))
        if self.munk is not None:
            self._set("munk", check_bool(self._where("munk"), self.munk))


@dataclass(frozen=True)
class BarrierRows(OptionGroup):
    """The barrier rows' shape (C3/C4). ``sigma``: the smoothing of ``|dh/dp|`` in the current
    term ``gamma sqrt(|dh/dp|^2 + sigma^2)`` of ``h_bar``. ``pair_lead`` (m): the pair rows keep
    points ``pair_lead`` ahead of the bows ``d_s + 2 pair_lead`` apart, which implies the paper's
    ``h_ij <= 0`` and puts ``tau_r`` in the row's first level (``marine_env.safety``); 0: the
    paper's ``h_ij``; ``None``: by the declared ``eps``. ``uniform_current``: the current is one
    field at every vessel, so a pair's rows take its worst case on the relative motion, where a
    common drift cancels; ``None``: from the env's current model. ``reverse_speed`` (m/s),
    ``reverse_gain`` (1/s): the surge input bounded below so that the estimated ``u`` stays above
    ``-reverse_speed`` (``-u_dot <= reverse_gain (u + reverse_speed)``,
    ``shields.rows.speed_limit``, beyond the paper); 0: off; ``None``: by the declared
    ``eps``."""

    NAME: ClassVar[str] = "barrier"
    FLAT: ClassVar[dict[str, str]] = {n: n for n in (
        "sigma", "pair_lead", "uniform_current", "reverse_speed", "reverse_gain")}

    sigma: float = 1e-2
    pair_lead: float | None = None
    uniform_current: bool | None = None
    reverse_speed: float | None = None
    reverse_gain: float = 10.0

    def __post_init__(self) -> None:
        self._set("sigma", check_positive(self._where("sigma"), self.sigma))
        if self.pair_lead is not None:
            self._set("pair_lead", check_number(
                self._where("pair_lead"), self.pair_lead, 0.0, 5.0,
                expected="None (automatic) or a distance in [0, 5] m"))
        if self.uniform_current is not None:
            self._set("uniform_current", check_bool(self._where("uniform_current"),
                                                    self.uniform_current))
        if self.reverse_speed is not None:
            self._set("reverse_speed", check_positive(self._where("reverse_speed"),
                                                      self.reverse_speed, allow_zero=True))
        self._set("reverse_gain", check_positive(self._where("reverse_gain"), self.reverse_gain))


@dataclass(frozen=True)
class ElasticFallback(OptionGroup):
    """The elastic fallback (``shields.fallback``): the QP solved again with an elastic variable
    ``e_r >= 0`` on every row, priced ``p_r (linear e_r + 1/2 weight e_r^2)``; ``priority`` the
    factor ``p_r`` per barrier kind ``(h_ij, h_R, h_phi, h_c)`` (the view rows give last by
    default), ``clf_priority`` the goal rows' (they give first by default)."""

    NAME: ClassVar[str] = "elastic"
    FLAT: ClassVar[dict[str, str]] = {"weight": "elastic_weight", "linear": "elastic_linear",
                                      "priority": "elastic_priority",
                                      "clf_priority": "elastic_clf_priority"}

    weight: float = 1e3
    linear: float = 1e4
    priority: tuple = (1.0, 1.0, 1e4, 1.0)
    clf_priority: float = 0.01

    def __post_init__(self) -> None:
        for name in ("weight", "linear", "clf_priority"):
            self._set(name, check_positive(self._where(name), getattr(self, name)))
        priority = self.priority
        if (not isinstance(priority, (tuple, list)) or len(priority) != 4
                or not all(is_real(p) and p > 0 for p in priority)):
            raise ValueError(f"{self._where('priority')}={priority!r}: expected 4 numbers > 0 "
                             "(h_ij, h_R, h_phi, h_c)")
        self._set("priority", tuple(float(p) for p in priority))


@dataclass(frozen=True)
class Calibration(OptionGroup):
    """The sampled Lipschitz tables of the margins (``shields.rows.lipschitz``; the Lipschitz
    margins of lemma robust CBF): ``samples`` states drawn from ``seed``, each sampled constant
    times ``lipschitz_safety >= 1``."""

    NAME: ClassVar[str] = "calibration"
    FLAT: ClassVar[dict[str, str]] = {"samples": "calibration_samples",
                                      "lipschitz_safety": "lipschitz_safety", "seed": "seed"}

    samples: int = 8000
    lipschitz_safety: float = 1.5
    seed: int = 0

    def __post_init__(self) -> None:
        self._set("samples", check_int(self._where("samples"), self.samples, 100))
        self._set("lipschitz_safety", check_number(
            self._where("lipschitz_safety"), self.lipschitz_safety, 1.0,
            expected="a factor >= 1"))
        self._set("seed", check_int(self._where("seed"), self.seed, 0))


@dataclass(frozen=True)
class ClusterResolve(OptionGroup):
    """The decentralized mode's neighbourhood re-solve (``shields.strategies.cluster``): after
    the elastic fallback, the agents with a relaxed barrier row and their partners within
    ``hops`` hops are solved again as one joint elastic QP per connected cluster (``resolve``:
    on). ``solver``: ``"auto"`` (the compiled block solver for small clusters, else by size),
    ``"batch"`` or an installed qpsolvers solver."""

    NAME: ClassVar[str] = "cluster"
    FLAT: ClassVar[dict[str, str]] = {"resolve": "cluster_resolve", "hops": "cluster_hops",
                                      "solver": "cluster_solver"}

    resolve: bool = True
    hops: int = 2
    solver: str = "auto"

    def __post_init__(self) -> None:
        self._set("resolve", check_bool(self._where("resolve"), self.resolve))
        self._set("hops", check_int(self._where("hops"), self.hops, 0))
        check_solver(self._where("solver"), self.solver)


#: The option groups, by their field in :class:`ShieldConfig`.
GROUPS: dict[str, type] = {g.NAME: g for g in (QPWeights, GoalRow, ViewRow, BarrierRows,
                                               ElasticFallback, Calibration, ClusterResolve)}
#: Each group field's flat name (``ResolvedShield``'s, the names before the grouping) ->
#: ``(group, field)``.
FLAT_NAMES: dict[str, tuple[str, str]] = {
    flat: (group, name) for group, cls in GROUPS.items() for name, flat in cls.FLAT.items()}
#: Options that only an experiment used, removed (reading a stored run drops them); the value
#: each had by default, which is the core's behaviour now.
RETIRED: dict[str, object] = {"nonnegative_gains": True, "gain_centre": 0.0,
                              "pair_backstop": False, "view_margin": "local"}


__all__ = ["CLF_ROWS", "FLAT_NAMES", "GROUPS", "OWN_SOLVERS", "RETIRED", "VIEW_BARRIERS",
           "BarrierRows", "Calibration", "ClusterResolve", "ElasticFallback", "GoalRow",
           "OptionGroup", "QPWeights", "ViewRow", "check_solver"]
