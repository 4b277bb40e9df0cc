"""``Shield``: a PettingZoo parallel wrapper that filters any proposed joint action through the
robust CBF-FxT-CLF QP on the estimate ``x_hat`` and steps the env with the solution.

One step: proposed action -> rows at ``x_hat`` (``rd2``) -> QP (``qp.assemble``) -> solve
(``solver``) -> certification -> applied action -> env physics -> ``info[agent]["shield"]``.

Guarantee behind ``certified`` (per step, per agent): the solve succeeded, no fallback acted, and
for every barrier of the agent, with ``s = h_bar(x_hat) + l_h_bar eps``:

1. the whole eps-ball of ``x_hat`` lies in the declared domain and in ``{h <= 0}``
   (``barrier_upper_bound <= 0``) and ``s <= 0``;
   (``M`` bounds the rate of change of that row along the motion, ``shields.lipschitz``)
2. the applied action meets the full robust row
   ``L_f h_bar + L_g h_bar tau + gamma |dh_bar/dp| + l_row eps + 1/2 M dt <= -delta s``
   at ``x_hat`` with ``0 <= delta <= 1/dt``.

Then for every current ``|w| <= gamma`` and every true state within ``eps`` of ``x_hat``, the true
``h_bar`` stays ``<= s (1 - delta t) <= 0`` over the held step, so ``h_dot <= -k h`` and the true
``h`` stays ``<= 0`` at every instant of the step (``shields.lipschitz`` for the constants). An
uncertified step may still be safe; it carries no guarantee.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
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
        scenario = self._base.scenario
        key = (scenario.fov_radius, scenario.fov_half_angle, scenario.safety_distance, self.gain)
        if key != self._calibrated_for:
            c = self.config
            self.bounds = cached_calibration(
                scenario.safety_distance, scenario.fov_radius, scenario.fov_half_angle,
                self._base.vessel, self._base.gamma, self.gain, c.sigma, self.domain,
                c.calibration_samples, c.seed, c.lipschitz_safety, self._base.eps, self._base.dt)
            self._calibrated_for = key

    def reset(self, seed=None, options=None):
        result = self.env.reset(seed=seed, options=options)
        self._calibrate()
        self.last_report = None
        return result

    # -- the filter ---------------------------------------------------------------------------
    def rows(self, x_hat: np.ndarray) -> tuple[Rows, BarrierTerms, ClfTerms, dict]:
        """Terms of every QP row at ``x_hat`` and the margins used."""
        base, c, lay = self._base, self.config, self._base.layout
        spec, eps, gamma = base.scenario.safety, base.eps, base.gamma
        terms = barrier_terms(x_hat, spec, lay, base.vessel, gamma, self.gain, c.sigma)
        h_hat, radius = upper_bound_and_radius(x_hat, eps, spec, lay)
        l_h_bar, l_row, rate = self.bounds.per_barrier(lay.kind, radius)
        if eps == 0.0:  # no estimation terms (and no inf * 0 outside the domain)
            l_h_bar, l_row = np.zeros_like(l_h_bar), np.zeros_like(l_row)
        sampled = 0.5 * rate * base.dt
        certified_margin = l_row * eps + sampled  # rows under which `certified` holds
        if c.margin == "full":
            shift = l_h_bar * eps
            margin = certified_margin
        else:  # the paper's l * eps with l the local gradient norm at x_hat
            shift = eps * terms.grad_norm
            margin = sampled if c.sampled_data else np.zeros(lay.n_barriers)
        if c.margin == "full" and not c.sampled_data:
            margin = l_row * eps
        # outside the calibrated domain the constants are inf: nothing is certified there, and
        # the QP keeps the paper's rows
        margin = np.where(np.isfinite(margin), margin, 0.0)
        shift = np.where(np.isfinite(shift), shift, 0.0)
        clf = clf_terms(x_hat, spec, base.vessel, gamma)
        v_hat = clf.v - spec.goal_level + eps * clf.grad_norm
        g1, g2 = c.fxt_exponents
        alpha = c.fxt_gain(base.scenario.t_bar)
        pos = np.maximum(v_hat, 0.0)
        rows = Rows(clf_lg=clf.lg_v, clf_rhs=-clf.lf_v - clf.push_v - alpha * pos**g1
                    - alpha * pos**g2, v_hat=v_hat, cbf_lg=terms.lg_h_bar,
                    cbf_rhs=-terms.lf_h_bar - terms.push_h_bar - margin,
                    h_bar_hat=terms.h_bar + shift)
        extra = {"certified_margin": certified_margin, "s": terms.h_bar + l_h_bar * eps,
                 "qp_margin": margin, "h_hat": h_hat}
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
        base, lay = self._base, self._base.layout
        if not ok:
            return np.zeros(lay.n_barriers, dtype=bool)
        tau = applied * base.action_scale
        tau_ab = np.concatenate([tau[lay.agent_a], tau[lay.agent_b] * lay.has_b[:, None]], axis=1)
        row = (terms.lf_h_bar + np.einsum("kc,kc->k", terms.lg_h_bar, tau_ab)
               + terms.push_h_bar + extra["certified_margin"])
        s = extra["s"]
        in_domain = self.domain.contains(x_hat, base.eps)
        tol = 1e-6 * (1.0 + np.abs(row))
        with np.errstate(invalid="ignore"):  # inf constants outside the domain: not certified
            return ((h_hat <= 0.0) & (s <= 0.0) & (dk >= 0.0) & (dk * base.dt <= 1.0)
                    & (row <= -dk * s + tol) & in_domain[lay.agent_a] & in_domain[lay.agent_b])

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
