"""Validated, frozen configuration of the shield."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import qpsolvers

from marine_env.validation import is_real

MARGINS = ("paper", "full")
FALLBACKS = ("elastic", "relaxed", "brake")
CLF_ROWS = ("paper", "sampled")
VIEW_BARRIERS = ("braking", "paper")
VIEW_MARGINS = ("local", "table")
MODES = ("centralized", "decentralized")  # shields.strategies.centralized
#: ``pair_lead=None``: the bow points' lead (m) and the largest ``eps`` it is used at (README,
#: "The pair barrier on bow points": above it the heading error steers the yaw coupling)
PAIR_LEAD, PAIR_LEAD_MAX_EPS = 0.5, 0.25
VIEW_MUNK_MAX_EPS = 0.25  # view_munk=None: the Munk-aware view row where eps is at most this
#: ``clf_row=None``: the sampled CLF row in centralized mode where the declared eps is at most
#: this, the paper's above and in decentralized mode (README, "Adversarial Monte-Carlo", "Stop 12"
#: and "Stop 13")
CLF_SAMPLED_MAX_EPS = 0.25
#: ``reverse_speed=None`` (the default): the reverse-speed limit (m/s) and the largest ``eps`` it
#: is used at (README, "The reverse-speed limit": 1.0 m/s, twice the declared current, so a vessel
#: can still back off its keep-off disc against it; at ``eps = 0.5`` more rows need the reverse
#: it withholds: at 0.5 m/s fallbacks 6.8% -> 12.1% in the gamma = eps = 0.5 cell)
REVERSE_SPEED, REVERSE_MAX_EPS = 1.0, 0.25
OWN_SOLVERS = ("auto", "batch")  # shields.solve.solver.resolve_solver, shields.solve.batch_qp


def _is_int(value) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)


def _positive(name: str, value, allow_zero: bool = False) -> None:
    if not is_real(value) or value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"ShieldConfig.{name}={value!r}: expected a finite number {bound}")


@dataclass(frozen=True)
class ShieldConfig:
    """Options of the robust CBF-FxT-CLF QP (paper eq. ``QP gen ideal``, generalized).

    - ``clf``: include the robust FxT-CLF rows (``False``: a pure safety filter, e.g. for RL).
    - ``slack_gain``: each CBF row has its own slack gain ``delta_k`` multiplying ``h_bar_hat``
      (the paper's ``delta_2, delta_3``); ``False`` uses the fixed class-K gain ``cbf_gain``.
    - ``nonnegative_gains``: bound the slack gains ``delta_k >= 0`` (``False``: free in sign, as
      in the paper; then a row whose ``h_bar_hat > 0`` lets ``h_bar`` grow).
    - ``gain_max_dt``: ``delta_k <= gain_max_dt / dt`` (the sampled-data bound under which the
      decay ``(1 - delta dt)`` stays non-negative; ``shields.solve.qp``); ``recovery_gain``: the
      least
      ``delta_k`` where ``h_bar_hat > 0`` (pull back into the set; 0 turns it off);
      ``gain_centre > 0``: each gain's cost is centred on the least gain that meets its row for
      every input in the box, capped at ``gain_centre`` (``shields.solve.qp.centre_gains``), so a
      row
      far from its boundary prices no input; 0 (default): centred at 0, as in the paper.
    - ``mu``: FxT exponent, ``gamma_1 = 1 + 1/mu``, ``gamma_2 = 1 - 1/mu``,
      ``alpha_1 = alpha_2 = mu pi / (2 T_bar)``.
    - Cost ``1/2 w_a |a - a_prop|^2 + 1/2 w_1 delta_1^2 + q delta_1 + 1/2 w_k delta_k^2`` on the
      normalized action ``a = tau / tau_max``: ``action_weight``, ``clf_slack_weight``,
      ``clf_slack_linear``, ``cbf_slack_weight``.
    - ``margin``: ``"paper"`` enforces the paper's rows (current worst case at both levels,
      estimation error as a shift of ``h_bar`` by its local gradient norm times eps);
      ``"full"`` also enforces the Lipschitz margins of the Lie derivatives over the eps-ball, the
      rows under which ``certified`` holds (``shields.rows.lipschitz``).
    - ``sampled_data``: add the margin for holding the control over ``dt``.
    - ``h_bar_gain``: ``k`` in ``h_bar = L_f h + ... + k h`` (default: the scenario's).
    - ``sigma``: smoothing of ``|dh/dp|`` in ``h_bar``.
    - ``solver``: ``"auto"`` (default: daqp on small QPs, piqp on large ones, the compiled
      block solver ``"batch"`` (``shields.solve.batch_qp``) on the decentralized mode's per-agent
      QPs; ``shields.solve.solver.resolve_solver``) or an installed qpsolvers solver name (checked
      at
      construction); ``residual_tol`` bounds the accepted constraint residual of its answer
      (checked on every solve).
    - ``fallback`` when the QP is infeasible or its solve fails (``shields.fallback``):
      ``"elastic"`` solves it again with a penalized elastic variable on every row, so only the
      rows that must give are relaxed (weights ``elastic_weight``, ``elastic_linear``, times
      ``elastic_priority`` per barrier kind ``h_ij, h_R, h_phi, h_c``, the view rows last by
      default: the exact penalty drives an input to its bound along any row that gives, and
      a pair row's ``tau_r`` coefficient (``pair_lead``) would otherwise spin a vessel out of
      its view cone; ``elastic_clf_priority`` for the goal rows, which give first by default);
      ``"relaxed"`` solves it again without its margins; ``"brake"`` brakes at once. Braking is
      the last resort of every chain. Agents with a relaxed row, or braking, are flagged
      ``fallback``; the certificate is checked on the applied action either way.
    - ``clf_row`` (``shields.rows.clf``): ``"paper"``: the paper's continuous-time row, linear in
      ``tau``, which limit-cycles under a current (issue 7); ``"sampled"`` asks eq. C2's
      decrease of ``V`` over ``clf_horizon`` seconds with the input held, its motion term
      averaged over the input's damped response (``None``: the env's ``dt``, the held step
      itself); ``clf_grid`` tangent points per input channel (plus the deadbeat one) carry its
      quadratic term into the QP. ``None`` (default, stops 12-13): ``"sampled"`` in centralized
      mode where the declared ``eps`` is at most :data:`CLF_SAMPLED_MAX_EPS`, ``"paper"`` above
      and in decentralized mode, where the two rows hold the dense crowds alike (N = 64: 1/20
      each, the same seed) and the paper's takes 1.5-1.9x less step time (README, "Stop 13").
      At eps <= 0.2 under
      the adversarial current the sampled row reaches 93-97% of the agents with 0 violating
      episodes and ~1% chatter (paper row: 76-95%, ~80% chatter), and with the reverse-speed
      limit it holds the dense crowds and the certified cell as the paper's row does; at
      gamma = eps = 0.5 it violates in 15/100 episodes against the paper row's 10/100, each
      during an elastic fallback (README, "Adversarial Monte-Carlo", "Stop 9" and "Stop 12").
    - ``view_barrier`` (``shields.rows.rd2``): the first level of ``h_phi``. ``"braking"``
    (default):
      ``h_bar = phi(e_stop) - phi(alpha_eff)`` on ``e_stop``, the heading error at which the
      vessel would stop turning under a yaw deceleration of ``view_decel`` times
      ``tau_r_max / m33``: it bounds the
      yaw rate everywhere in the cone, so the set is viable under the input bound. ``"paper"``:
      ``L_f h + ... + k h`` as for the other barriers, which lets a vessel spin through ``e = 0``
      faster than its yaw moment can stop it before ``|e| = alpha`` (README, "The view barrier").
    - ``view_munk``: with the braking view barrier, the deceleration falls with the Munk
      moment ``(m11 - m22) u v`` that braking the yaw rate may have to work against (to the
      share ``1 - |m11 - m22| |u v| / tau_r_max`` of it, soft floor 0.5; ``shields.rows.rd2``), so
      the view row sees ``tau_u`` and can slow a fast, sliding vessel down; ``False``
      (default): a constant deceleration; ``None``: on where the declared ``eps`` is at most
      :data:`VIEW_MUNK_MAX_EPS` (its local margin below grows with the estimate's uncertainty
      in ``u v``). Measured in stop 8 (README, "The view rows' margin at the state"): it closes
      the dense crowd's view losses, and costs a red-team collision and fallbacks at N = 4.
    - ``view_margin`` (with the braking view barrier and ``sampled_data``): the view rows'
      margin. ``"local"`` (default): the row's largest change over the headings and speeds
      the true state can hold within the step (its eps-ball around ``x_hat`` widened by the
      step's reach, accelerations times ``lipschitz_safety``; ``shields.rows.margins.
      view_step_change``), where that is below the tables' (the QP's, the certificate's, and
      ``margin="full"``'s ``l_row eps + 1/2 M dt``); ``"table"``: the tables' alone
      (``shields.rows.lipschitz``), which the Munk row makes steep at a speed cell's fast, turning
      corners.
    - ``pair_lead`` (``marine_env.safety._lead_pair``): the shield's pair rows keep points
      ``pair_lead`` metres ahead of the bows ``d_s + 2 pair_lead`` apart, which implies the
      paper's ``h_ij <= 0`` and puts ``tau_r`` in the row's first level: two vessels bow to bow
      can turn apart, not only back off (the paper's ``h_ij`` sees ``tau_u`` only, ``tau_r``
      at relative degree 3). ``None`` (default): :data:`PAIR_LEAD` where the declared ``eps``
      is at most :data:`PAIR_LEAD_MAX_EPS`, the paper's ``h_ij`` above (a heading error of
      0.5 rad steers the yaw coupling; README, "The pair barrier on bow points"); ``0``: the
      paper's ``h_ij``. The env's true-state safety is always the paper's ``h_ij``.
    - ``pair_backstop`` (with a lead > 0; ``shields.rows.stage``): a pair whose bow-point row is
      out of its set at ``x_hat`` (``h_hat > 0`` or ``h_bar_hat > 0``) while the paper's row on
      the centres is inside its own uses the paper's row for that step. Each row keeps its own
      set, both sets imply ``h_ij <= 0``, and a row is switched to only from inside its set, so
      a pair the bow points' wider span cannot hold (a crowd, a start closer than the span)
      keeps the paper's guarantee instead of an elastic recovery; ``False`` (default): the
      bow-point row everywhere.
    - ``uniform_current``: the current is one field at every vessel, so a pair's rows take its
      worst case on the pair's relative motion, where a common drift cancels (``shields.rows.rd2``;
      sound only for such a current). ``None`` (default): from the env's declared current
      model (``marine_env.disturbances.UNIFORM_CURRENTS``: ``none``, ``constant``,
      ``time_varying``; ``field`` and ``adversarial`` push each vessel apart).
    - ``mode`` (``shields.strategies.centralized``): ``"centralized"`` (default) solves one joint
    QP over
      every barrier; ``"decentralized"`` one small QP per agent on the pairs whose ``h_bar`` can
      reach 0 within the step, each pair row split between its two agents
      (``shields.strategies.decentralized``).
    - ``cluster_resolve`` (decentralized mode; ``shields.strategies.cluster``): after the elastic
      fallback, the agents with a relaxed barrier row and their partners within
      ``cluster_hops`` hops over the step's pairs are solved again as joint elastic QPs, one
      per connected cluster (pairs to agents outside keep those agents' actions fixed); a
      cluster's answer is taken where it relaxes no more than the agents' QPs did. Default
      2 hops, measured (random N = 64, adversarial current 0.5, eps 0, seeds 20000-20039,
      violating episodes): off 36/40; the seeds alone 14/20 (first 20 seeds); hops 1, 2: 12,
      9 of 40; the whole connected component 8/40 with a slower tail; centralized 10/40
      (README, "Neighbourhood re-solve"). ``cluster_solver``: ``"auto"`` (the compiled block
      solver while the largest cluster has at most
      ``shields.strategies.cluster.CLUSTER_BATCH_MAX_AGENTS``
      agents, above it the joint QP's size picks: piqp on large ones), ``"batch"`` or an
      installed qpsolvers solver name.
    - ``reverse_speed`` (m/s), ``reverse_gain`` (1/s): the reverse-speed limit
      (``shields.rows.speed_limit``, a departure from the paper): the surge input is bounded below
      so
      that the estimated ``u`` stays above ``-reverse_speed`` (the first-order barrier
      ``-u_dot <= k (u + u_rev)``), which keeps a vessel backing out of a crowd away from the
      fast, sliding reverse in which the Munk moment takes the yaw authority the view row
      needs; ``None`` (default): :data:`REVERSE_SPEED` (1.0 m/s) where the declared ``eps``
      is at most :data:`REVERSE_MAX_EPS`, off above (its wider margins need more of the
      reverse the limit withholds: more fallbacks, no fewer violations); ``0``: off. With
      ``v r = 0`` it does not bind at ``u >= -0.1 m/s`` (default gain). At 0.5 m/s (stop 11)
      it was no more than the declared current, and under the paper's time-varying current
      (gamma 0.5, eps 0) a vessel facing its point of interest could not back off the keep-off
      disc against it (N = 64: 14/20 violating episodes, all ``h_c``, against 2/20 off and
      2/20 at 1.0 m/s; README, "The reverse-speed limit").
    - ``timings_in_info``: also put wall-clock times in ``info`` (off: a seed replays bit for
      bit; they are always in ``Shield.last_report.timings``).
    """

    clf: bool = True
    slack_gain: bool = True
    nonnegative_gains: bool = True
    gain_max_dt: float = 1.0
    recovery_gain: float = 1.0
    gain_centre: float = 0.0
    cbf_gain: float = 1.0
    mu: float = 2.0
    action_weight: float = 1.0
    clf_slack_weight: float = 100.0
    clf_slack_linear: float = 10.0
    cbf_slack_weight: float = 0.1
    margin: str = "paper"
    sampled_data: bool = True
    h_bar_gain: float | None = None
    sigma: float = 1e-2
    solver: str = "auto"
    residual_tol: float = 1e-6
    fallback: str = "elastic"
    elastic_weight: float = 1e3
    elastic_linear: float = 1e4
    elastic_priority: tuple = (1.0, 1.0, 1e4, 1.0)
    elastic_clf_priority: float = 0.01
    calibration_samples: int = 8000
    lipschitz_safety: float = 1.5
    seed: int = 0
    timings_in_info: bool = False
    clf_row: str | None = None
    clf_horizon: float | None = 4.0
    clf_grid: int = 5
    view_barrier: str = "braking"
    view_decel: float = 0.9
    view_munk: bool | None = False
    view_margin: str = "local"
    pair_lead: float | None = None
    pair_backstop: bool = False
    uniform_current: bool | None = None
    mode: str = "centralized"
    cluster_resolve: bool = True
    cluster_hops: int = 2
    cluster_solver: str = "auto"
    reverse_speed: float | None = None
    reverse_gain: float = 10.0

    def __post_init__(self) -> None:
        for name in ("clf", "slack_gain", "nonnegative_gains", "sampled_data", "timings_in_info",
                     "cluster_resolve", "pair_backstop"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"ShieldConfig.{name}={getattr(self, name)!r}: expected a bool")
        for name in ("cbf_gain", "action_weight", "clf_slack_weight", "cbf_slack_weight",
                     "sigma", "residual_tol", "elastic_weight", "elastic_linear",
                     "gain_max_dt", "elastic_clf_priority"):
            _positive(name, getattr(self, name))
        _positive("clf_slack_linear", self.clf_slack_linear, allow_zero=True)
        _positive("recovery_gain", self.recovery_gain, allow_zero=True)
        _positive("gain_centre", self.gain_centre, allow_zero=True)
        if self.reverse_speed is not None:
            _positive("reverse_speed", self.reverse_speed, allow_zero=True)
        _positive("reverse_gain", self.reverse_gain)
        priority = self.elastic_priority
        if (not isinstance(priority, (tuple, list)) or len(priority) != 4
                or not all(is_real(p) and p > 0 for p in priority)):
            raise ValueError(f"ShieldConfig.elastic_priority={priority!r}: expected 4 numbers > 0 "
                             "(h_ij, h_R, h_phi, h_c)")
        object.__setattr__(self, "elastic_priority", tuple(float(p) for p in priority))
        _positive("mu", self.mu)
        if self.mu <= 1:
            raise ValueError(f"ShieldConfig.mu={self.mu!r}: expected mu > 1 (paper Lemma 2)")
        if self.h_bar_gain is not None:
            _positive("h_bar_gain", self.h_bar_gain)
        if self.margin not in MARGINS:
            raise ValueError(f"ShieldConfig.margin={self.margin!r}: expected one of {MARGINS}")
        if self.clf_row is not None and self.clf_row not in CLF_ROWS:
            raise ValueError(f"ShieldConfig.clf_row={self.clf_row!r}: expected one of {CLF_ROWS}")
        if self.clf_horizon is not None:
            _positive("clf_horizon", self.clf_horizon)
        if not _is_int(self.clf_grid) or self.clf_grid < 2:
            raise ValueError(f"ShieldConfig.clf_grid={self.clf_grid!r}: expected an integer >= 2")
        if self.view_munk is not None and not isinstance(self.view_munk, bool):
            raise ValueError(f"ShieldConfig.view_munk={self.view_munk!r}: expected a bool or None")
        if self.view_margin not in VIEW_MARGINS:
            raise ValueError(f"ShieldConfig.view_margin={self.view_margin!r}: expected one of "
                             f"{VIEW_MARGINS}")
        if self.view_barrier not in VIEW_BARRIERS:
            raise ValueError(f"ShieldConfig.view_barrier={self.view_barrier!r}: expected one of "
                             f"{VIEW_BARRIERS}")
        if self.uniform_current is not None and not isinstance(self.uniform_current, bool):
            raise ValueError(f"ShieldConfig.uniform_current={self.uniform_current!r}: expected "
                             "None (from the env's current model) or a bool")
        if self.pair_lead is not None and not (is_real(self.pair_lead)
                                               and 0 <= self.pair_lead <= 5):
            raise ValueError(f"ShieldConfig.pair_lead={self.pair_lead!r}: expected None (auto) "
                             f"or a distance in [0, 5] m")
        if not (is_real(self.view_decel) and 0 < self.view_decel <= 1):
            raise ValueError(f"ShieldConfig.view_decel={self.view_decel!r}: expected a fraction "
                             "in (0, 1] of the largest yaw acceleration tau_r_max / m33")
        if self.mode not in MODES:
            raise ValueError(f"ShieldConfig.mode={self.mode!r}: expected one of {MODES}")
        if self.fallback not in FALLBACKS:
            raise ValueError(f"ShieldConfig.fallback={self.fallback!r}: "
                             f"expected one of {FALLBACKS}")
        for name in ("solver", "cluster_solver"):
            value = getattr(self, name)
            if not isinstance(value, str) or (
                    value not in OWN_SOLVERS and value not in qpsolvers.available_solvers):
                raise ValueError(f"ShieldConfig.{name}={value!r}: expected one of {OWN_SOLVERS}"
                                 f" or the installed solvers {sorted(qpsolvers.available_solvers)}")
        for name, low in (("calibration_samples", 100), ("seed", 0), ("cluster_hops", 0)):
            value = getattr(self, name)
            if not _is_int(value) or value < low:
                raise ValueError(f"ShieldConfig.{name}={value!r}: expected an integer >= {low}")
            object.__setattr__(self, name, int(value))
        _positive("lipschitz_safety", self.lipschitz_safety)
        if self.lipschitz_safety < 1:
            raise ValueError(f"ShieldConfig.lipschitz_safety={self.lipschitz_safety!r}: "
                             "expected a factor >= 1")

    @property
    def fxt_exponents(self) -> tuple[float, float]:
        """``(gamma_1, gamma_2) = (1 + 1/mu, 1 - 1/mu)``."""
        return 1.0 + 1.0 / self.mu, 1.0 - 1.0 / self.mu

    def lead_for(self, eps: float) -> float:
        """The pair barrier's bow-point lead (m) for the declared estimation bound ``eps``:
        ``pair_lead``, or with ``None`` :data:`PAIR_LEAD` where ``eps <= PAIR_LEAD_MAX_EPS``
        and 0 (the paper's ``h_ij``) above."""
        if self.pair_lead is not None:
            return float(self.pair_lead)
        return PAIR_LEAD if eps <= PAIR_LEAD_MAX_EPS else 0.0

    def clf_row_for(self, eps: float) -> str:
        """The CLF row at the declared ``eps``: ``clf_row``, or with ``None`` ``"sampled"`` in
        centralized mode where ``eps <= CLF_SAMPLED_MAX_EPS``, else ``"paper"``."""
        if self.clf_row is not None:
            return self.clf_row
        sampled = self.mode == "centralized" and eps <= CLF_SAMPLED_MAX_EPS
        return "sampled" if sampled else "paper"

    def clf_cuts_for(self, eps: float) -> int:
        """Tangent cuts per input channel of the CLF row at the declared ``eps`` (0: the paper's
        row, which has none)."""
        return self.clf_grid + 1 if self.clf_row_for(eps) == "sampled" else 0

    def munk_for(self, eps: float) -> bool:
        """Whether the braking view row's deceleration is Munk-aware at the declared ``eps``:
        ``view_munk``, or with ``None`` where ``eps <= VIEW_MUNK_MAX_EPS``."""
        return self.view_munk if self.view_munk is not None else eps <= VIEW_MUNK_MAX_EPS

    def reverse_for(self, eps: float) -> float:
        """The reverse-speed limit (m/s, 0: off) at the declared ``eps``: ``reverse_speed``, or
        with ``None`` :data:`REVERSE_SPEED` where ``eps <= REVERSE_MAX_EPS`` and 0 above."""
        if self.reverse_speed is not None:
            return float(self.reverse_speed)
        return REVERSE_SPEED if eps <= REVERSE_MAX_EPS else 0.0

    def fxt_gain(self, t_bar: float) -> float:
        """``alpha_1 = alpha_2 = mu pi / (2 T_bar)``: convergence within ``T_bar``."""
        return self.mu * np.pi / (2.0 * t_bar)


def parse_options(items: list[str]) -> dict:
    """``["name=value", ...]`` (a CLI's ``--shield`` strings) -> ShieldConfig options, each value
    read as its field's annotated type (bool: true/false; ``none`` where the field takes None);
    validated by building the config."""
    out = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or name not in ShieldConfig.__dataclass_fields__:
            raise ValueError(f"shield option {item!r}: expected name=value with a ShieldConfig "
                             f"field name ({', '.join(ShieldConfig.__dataclass_fields__)})")
        kinds = {k.strip() for k in str(ShieldConfig.__dataclass_fields__[name].type).split("|")}
        if "None" in kinds and text.lower() == "none":
            out[name] = None
        elif "bool" in kinds:
            if text.lower() not in ("true", "false"):
                raise ValueError(f"shield option {item!r}: expected true or false"
                                 + (" or none" if "None" in kinds else ""))
            out[name] = text.lower() == "true"
        elif kinds & {"int", "float"}:
            try:
                out[name] = int(text) if "float" not in kinds else float(text)
            except ValueError:
                raise ValueError(f"shield option {item!r}: expected a number") from None
        else:
            out[name] = text
    ShieldConfig(**out)  # the config's own checks and messages
    return out
