"""``Shield``: a PettingZoo parallel wrapper that filters any proposed joint action through the
robust CBF-FxT-CLF QP on the estimate ``x_hat`` and steps the env with the solution.

One step: proposed action -> rows at ``x_hat`` (``rd2``) -> QP (``qp.assemble``) -> solve
(``solver``) -> certification -> applied action -> env physics -> ``info[agent]["shield"]``.

Guarantee behind ``certified`` (per step, per agent): the solve succeeded, no fallback acted, and
for every barrier of the agent, with ``s = h_bar(x_hat) + l_h_bar eps``:

1. the whole eps-ball of ``x_hat`` lies in the declared domain and in ``{h <= 0}``
   (``barrier_upper_bound <= 0``) and ``s <= 0``;
2. the applied action meets the full robust row
   ``L_f h_bar + L_g h_bar tau + gamma |dh_bar/dp| + l_row eps + 1/2 M dt <= -delta s``
   at ``x_hat`` with ``0 <= delta <= 1/dt`` (``l_row`` bounds the row's change over the eps-ball,
   ``M`` its rate of change along the motion; ``shields.lipschitz``).

Then for every current ``|w| <= gamma`` and every true state within ``eps`` of ``x_hat``, the true
``h_bar`` stays ``<= s (1 - delta t) <= 0`` over the held step, so ``h_dot <= -k h`` and the true
``h`` stays ``<= 0`` at every instant of the step (``shields.lipschitz`` for the constants). An
uncertified step may still be safe; it carries no guarantee.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
from numba import njit
from pettingzoo.utils import BaseParallelWrapper

from marine_env.safety import upper_bound_and_radius
from shields.config import ShieldConfig
from shields.lipschitz import LipschitzBounds, SafetyDomain, cached_calibration
from shields.qp import QPStructure, Rows, assemble, unpack
from shields.rd2 import BarrierTerms, ClfTerms, barrier_terms, clf_terms
from shields.report import StepReport
from shields.solver import PiqpSession, SolveResult, solve


def braking_action(x_hat: np.ndarray, speed_scale: float = 0.2) -> np.ndarray:
    """Backup control: surge force and yaw moment opposing the estimated ``u`` and ``r``."""
    return np.clip(-np.nan_to_num(x_hat[:, [3, 5]]) / speed_scale, -1.0, 1.0)


class Shield(BaseParallelWrapper):
    """Robust CBF-FxT-CLF QP shield. ``Shield(env, config=None, **options)`` with options as
    :class:`shields.config.ShieldConfig`. The env must expose the read-only model of
    ``marine_env.MarineVehiclesEnv`` (scenario, vessel, gamma, eps, dt, layout, x_hat)."""

    def __init__(self, env, config: ShieldConfig | None = None, **options) -> None:
        super().__init__(env)
        self.config = config if config is not None else ShieldConfig(**options)
        base = env.unwrapped
        for name in ("scenario", "vessel", "gamma", "eps", "dt", "layout", "validate_actions"):
            if not hasattr(base, name):
                raise TypeError(f"Shield needs env.unwrapped.{name}; got {type(base).__name__}")
        self._base = base
        self.structure = QPStructure(base.layout, self.config.clf, self.config.slack_gain)
        self.domain = SafetyDomain.for_vessel(base.vessel)
        self._calibrated_for = None
        self.bounds: LipschitzBounds | None = None
        self.last_report: StepReport | None = None
        self._session = PiqpSession()

    @property
    def gain(self) -> float:
        c = self.config
        return c.h_bar_gain if c.h_bar_gain is not None else self._base.scenario.h_bar_gain

    def _calibrate(self) -> None:
        """Constants for this scenario. They do not depend on ``R`` itself (it only shifts
        ``h_R``), only on the range of radii sampled, so ``R`` is rounded up to 5 m and random
        scenarios share one calibration."""
        scenario = self._base.scenario
        radius = 5.0 * np.ceil(scenario.fov_radius / 5.0)
        key = (radius, scenario.fov_half_angle, scenario.safety_distance, self.gain)
        if key != self._calibrated_for:
            c = self.config
            self.bounds = cached_calibration(
                scenario.safety_distance, radius, scenario.fov_half_angle, self._base.vessel,
                self._base.gamma, self.gain, c.sigma, self.domain, c.calibration_samples,
                c.seed, c.lipschitz_safety, self._base.eps, self._base.dt)
            self._calibrated_for = key

    def reset(self, seed=None, options=None):
        result = self.env.reset(seed=seed, options=options)
        self._calibrate()
        self.last_report = None
        return result

    # -- the filter ---------------------------------------------------------------------------
    def rows(self, x_hat: np.ndarray) -> tuple[Rows, BarrierTerms, ClfTerms, dict]:
        """Terms of every QP row at ``x_hat`` and the margins used (``_margins``)."""
        base, c, lay = self._base, self.config, self._base.layout
        spec, eps, gamma = base.scenario.safety, base.eps, base.gamma
        terms = barrier_terms(x_hat, spec, lay, base.vessel, gamma, self.gain, c.sigma)
        h_hat, radius = upper_bound_and_radius(x_hat, eps, spec, lay)
        cbf_rhs, h_bar_hat, certified_margin, s, qp_margin = _margins(
            terms.h_bar, terms.lf_h_bar, terms.push_h_bar, terms.grad_norm, lay.kind, radius,
            self.bounds.tables, self.bounds.bin_width, eps, base.dt, c.margin == "full",
            c.sampled_data)
        clf = clf_terms(x_hat, spec, base.vessel, gamma)
        g1, g2 = c.fxt_exponents
        clf_rhs, v_hat = _clf_rows(clf.v, clf.lf_v, clf.push_v, clf.grad_norm, spec.goal_level,
                                   eps, c.fxt_gain(base.scenario.t_bar), g1, g2)
        rows = Rows(clf_lg=clf.lg_v, clf_rhs=clf_rhs, v_hat=v_hat, cbf_lg=terms.lg_h_bar,
                    cbf_rhs=cbf_rhs, h_bar_hat=h_bar_hat)
        extra = {"certified_margin": certified_margin, "s": s, "qp_margin": qp_margin,
                 "h_hat": h_hat}
        return rows, terms, clf, extra

    def filter(self, proposal: np.ndarray, x_hat: np.ndarray | None = None
               ) -> tuple[np.ndarray, StepReport]:
        """Applied normalized joint action (N, 2) for a proposed one, and the step's report."""
        base, c, lay, s = self._base, self.config, self._base.layout, self.structure
        if self.bounds is None:
            self._calibrate()
        x_hat = base.x_hat if x_hat is None else x_hat
        clock = time.perf_counter
        t0 = clock()
        rows, terms, clf, extra = self.rows(x_hat)
        t1 = clock()
        weights = (c.action_weight, c.clf_slack_weight, c.clf_slack_linear, c.cbf_slack_weight,
                   c.cbf_gain, c.nonnegative_gains)
        problem = assemble(rows, proposal, base.action_scale, s, *weights)
        t2 = clock()
        result: SolveResult = solve(problem, c.solver, c.residual_tol, self._session)
        fallback, status, message = not result.ok, result.status, result.message
        if not result.ok and c.fallback == "relaxed":
            relaxed = assemble(replace(rows, cbf_rhs=rows.cbf_rhs + extra["qp_margin"]),
                               proposal, base.action_scale, s, *weights)
            second = solve(relaxed, c.solver, c.residual_tol, self._session)
            message = f"{result.message}; relaxed QP: {second.status} {second.message}".strip()
            result = replace(second, solver_time=second.solver_time + result.solver_time)
        t3 = clock()
        if result.ok:
            applied, d1, dk = unpack(result.z, s)
            applied = np.clip(applied, -1.0, 1.0)
            if not c.slack_gain:
                dk = np.full(lay.n_barriers, c.cbf_gain)
        else:
            applied = braking_action(x_hat)
            d1, dk = np.full(lay.n_agents, np.nan), np.full(lay.n_barriers, np.nan)
        h_hat = extra["h_hat"]
        certified = self._certify(not fallback, x_hat, applied, dk, terms, extra, h_hat)
        t4 = clock()
        report = StepReport(
            proposed=proposal, applied=applied, delta_clf=d1, delta_cbf=dk, h_hat=h_hat,
            h_bar_hat=rows.h_bar_hat, v=clf.v, v_hat=rows.v_hat, status=status,
            message=message, fallback=fallback, certified_barrier=certified,
            solve_time=t4 - t0, solver_time=result.solver_time,
            timings={"rows": t1 - t0, "assembly": t2 - t1, "solve": t3 - t2, "certify": t4 - t3,
                     "solver": result.solver_time})
        self.last_report = report
        return applied, report

    def _certify(self, ok, x_hat, applied, dk, terms: BarrierTerms, extra, h_hat) -> np.ndarray:
        """Per-barrier certificate of the step (module docstring)."""
        base, lay, d = self._base, self._base.layout, self.domain
        if not ok:
            return np.zeros(lay.n_barriers, dtype=bool)
        return _certificate(terms.lf_h_bar, terms.lg_h_bar, terms.push_h_bar,
                            extra["certified_margin"], extra["s"], h_hat, dk,
                            applied * base.action_scale, x_hat, lay.agent_a, lay.agent_b,
                            lay.has_b, base.eps, base.dt, d.u_max, d.v_max, d.r_max)

    # -- the wrapped step ---------------------------------------------------------------------
    def step(self, actions: dict):
        proposal, _ = self._base.validate_actions(actions)  # clear errors, env untouched
        agents = list(self._base.agents)
        applied, report = self.filter(proposal)
        observations, rewards, terminations, truncations, infos = self.env.step(
            {a: applied[i] for i, a in enumerate(agents)})
        start = time.perf_counter()
        for agent, extra in report.agent_infos(agents, self._base.layout).items():
            infos[agent].update(extra)
        report.timings["info"] = time.perf_counter() - start
        return observations, rewards, terminations, truncations, infos


@njit(cache=True)
def _margins(h_bar, lf, push, grad_norm, kind, radius, tables, bin_width, eps, dt, full,
             sampled_data):
    """Per barrier: the CBF row's right-hand side and ``h_bar_hat`` as enforced in the QP, the
    certified margin ``l_row eps + 1/2 M dt``, ``s = h_bar + l_h_bar eps`` and the QP's margin.

    ``tables`` (3, 3, B+1): ``l_h_bar``, ``l_row``, ``M`` by kind and radius bin (last bin inf).
    Outside the calibrated domain the constants are inf: nothing is certified there, and the QP
    keeps the paper's rows. In ``paper`` mode the estimation shift is the local gradient norm of
    ``h_bar`` times eps (the paper's ``l eps`` with ``l`` taken at ``x_hat``).
    """
    k = kind.shape[0]
    rhs, h_bar_hat, certified, s, margin = (np.empty(k), np.empty(k), np.empty(k), np.empty(k),
                                            np.empty(k))
    last = tables.shape[2] - 1
    for m in range(k):
        b = min(int(radius[m] / bin_width), last)
        l_h_bar, l_row, rate = tables[0, kind[m], b], tables[1, kind[m], b], tables[2, kind[m], b]
        if eps == 0.0:
            l_h_bar, l_row = 0.0, 0.0
        sampled = 0.5 * rate * dt
        certified[m] = l_row * eps + sampled
        s[m] = h_bar[m] + l_h_bar * eps
        if full:
            shift = l_h_bar * eps
            mg = certified[m] if sampled_data else l_row * eps
        else:
            shift = eps * grad_norm[m]
            mg = sampled if sampled_data else 0.0
        margin[m] = mg if np.isfinite(mg) else 0.0
        h_bar_hat[m] = h_bar[m] + (shift if np.isfinite(shift) else 0.0)
        rhs[m] = -lf[m] - push[m] - margin[m]
    return rhs, h_bar_hat, certified, s, margin


@njit(cache=True)
def _clf_rows(v, lf, push, grad_norm, goal_level, eps, alpha, g1, g2):
    """Robust FxT-CLF rows (paper eq. C2): right-hand side and ``V_hat`` per agent."""
    n = v.shape[0]
    rhs, v_hat = np.empty(n), np.empty(n)
    for i in range(n):
        v_hat[i] = v[i] - goal_level + eps * grad_norm[i]
        pos = max(v_hat[i], 0.0)
        rhs[i] = -lf[i] - push[i] - alpha * pos**g1 - alpha * pos**g2
    return rhs, v_hat


@njit(cache=True)
def _certificate(lf, lg, push, certified_margin, s, h_hat, dk, tau, x_hat, agent_a, agent_b,
                 has_b, eps, dt, u_max, v_max, r_max):
    """The per-barrier certificate of the module docstring, for the applied ``tau``."""
    n, k = x_hat.shape[0], lf.shape[0]
    in_domain = np.empty(n, dtype=np.bool_)
    for i in range(n):  # the whole eps-ball of speeds inside the declared domain
        in_domain[i] = (abs(x_hat[i, 3]) + eps <= u_max and abs(x_hat[i, 4]) + eps <= v_max
                        and abs(x_hat[i, 5]) + eps <= r_max)
    out = np.empty(k, dtype=np.bool_)
    for m in range(k):
        a, b = agent_a[m], agent_b[m]
        row = lf[m] + push[m] + certified_margin[m] + lg[m, 0] * tau[a, 0] + lg[m, 1] * tau[a, 1]
        if has_b[m]:
            row += lg[m, 2] * tau[b, 0] + lg[m, 3] * tau[b, 1]
        tol = 1e-6 * (1.0 + abs(row))
        out[m] = (h_hat[m] <= 0.0 and s[m] <= 0.0 and dk[m] >= 0.0 and dk[m] * dt <= 1.0
                  and row <= -dk[m] * s[m] + tol and in_domain[a] and in_domain[b])
    return out
