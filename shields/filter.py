"""The filter core: ``SafetyFilter(model, config).filter(x_hat, proposal) -> (applied, report)``.

It knows no PettingZoo. One call runs the pipeline, each stage in its own module:
rows at ``x_hat`` (``rd2``, ``clf``, ``margins``) -> assembly (``qp``) -> solve (``solver``) ->
fallback (``fallback``) -> certificate (``certificate``) -> report (``report``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from marine_env.disturbances import UNIFORM_CURRENTS
from marine_env.safety import BarrierLayout
from marine_env.scenarios import Scenario
from marine_env.vessel import VesselParams
from shields.certificate import clip_and_certify
from shields.config import ShieldConfig
from shields.fallback import RELAXED_TOL, braking_action
from shields.fast_path import first_solve
from shields.report import StepReport, reversal
from shields.rows.clf import fixed_time_clf_rows
from shields.rows.lipschitz import LipschitzBounds, SafetyDomain, cached_calibration
from shields.rows.rd2 import BarrierTerms, ClfTerms
from shields.rows.stage import RowsStage
from shields.solve.qp import QPStructure, Rows, Weights, assemble
from shields.solve.sessions import SolverSessions
from shields.solve.solver import SolveResult, resolve_solver, solve
from shields.strategies.centralized import make_strategy


@dataclass(frozen=True)
class FilterModel:
    """What the filter knows of the world: the model and the declared bounds, never the true
    state."""

    scenario: Scenario
    vessel: VesselParams
    gamma: float
    eps: float
    dt: float
    layout: BarrierLayout
    action_scale: np.ndarray  # tau_max
    #: the declared current model is one field at every vessel (``UNIFORM_CURRENTS``)
    uniform_current: bool = False

    @classmethod
    def from_env(cls, env) -> FilterModel:
        """The read-only model exposed by ``marine_env.MarineVehiclesEnv``."""
        return cls(env.scenario, env.vessel, env.gamma, env.eps, env.dt, env.layout,
                   env.action_scale, env.config.current in UNIFORM_CURRENTS)


class SafetyFilter:
    """Robust CBF-FxT-CLF QP filter of a joint action (module docstring). Picklable: the solver
    sessions are rebuilt on the next solve."""

    def __init__(self, model: FilterModel, config: ShieldConfig) -> None:
        self.config = config
        self.domain = SafetyDomain.for_vessel(model.vessel)
        self.bounds: LipschitzBounds | None = None
        self._calibrated_for = None
        self._plain_bounds: LipschitzBounds | None = None
        self.set_model(model)

    # -- model and constants ------------------------------------------------------------------
    def set_model(self, model: FilterModel) -> None:
        """Use ``model`` (e.g. a new random scenario after reset); re-calibrates if needed."""
        c = self.config
        self.model = model
        vessel, braking = model.vessel, c.view_barrier == "braking"
        decel = c.view_decel * vessel.tau_r_max / vessel.m33
        munk = abs(vessel.m11 - vessel.m22) / vessel.tau_r_max  # the Munk moment's share
        self.spec = replace(model.scenario.safety,  # what the rows use (shields.rows.rd2)
                            view_decel=decel if braking else 0.0,
                            view_munk=munk if braking and c.munk_for(model.eps) else 0.0,
                            pair_lead=c.lead_for(model.eps),
                            uniform_current=(model.uniform_current if c.uniform_current is None
                                             else c.uniform_current))
        self.strategy = make_strategy(model, c, self.gain)  # shields.strategies.centralized: by
                                                            # config.mode
        self.layout = model.layout  # the barriers of the last step (decentralized: its pairs)
        self.structure, self.elastic_structure = self.strategy.structures(
            self.strategy.layout(model.scenario.initial_states))
        self.weights = Weights(c.action_weight, c.clf_slack_weight, c.clf_slack_linear,
                               c.cbf_slack_weight, c.cbf_gain, c.nonnegative_gains,
                               c.elastic_weight, c.elastic_linear, c.elastic_priority,
                               c.elastic_clf_priority, c.gain_max_dt / model.dt,
                               c.recovery_gain, c.gain_centre)
        self._rows_stage = None  # shields.rows.stage, packed per layout and calibration
        self.fast_path_static = (None, None)  # shields.fast_path._constants, per structure
        g1, g2 = c.fxt_exponents  # the CLF rows' arguments (shields.rows.clf.fixed_time_clf_rows)
        self._clf_args = (self.spec.goal_level, model.eps, c.fxt_gain(model.scenario.t_bar), g1,
                          g2, c.clf_row_for(model.eps), c.clf_horizon or model.dt,
                          model.action_scale, model.vessel.input_gain, c.clf_grid)
        self._calibrate()
        self.reset()

    @property
    def gain(self) -> float:
        c = self.config
        return c.h_bar_gain if c.h_bar_gain is not None else self.model.scenario.h_bar_gain

    def _calibrate(self) -> None:
        """Constants for this scenario. They do not depend on ``R`` itself (it only shifts
        ``h_R``), only on the range of radii sampled, so ``R`` is rounded up to 5 m and random
        scenarios share one calibration."""
        m, c = self.model, self.config
        scenario = m.scenario
        radius = 5.0 * np.ceil(scenario.fov_radius / 5.0)
        key = (radius, scenario.fov_half_angle, scenario.safety_distance, scenario.keep_off,
               self.spec.view_decel, self.spec.pair_lead, self.spec.view_munk, self.gain,
               m.gamma, m.eps, m.dt, m.vessel, self.spec.uniform_current)
        if key != self._calibrated_for:
            self.bounds = self._calibration(self.spec.pair_lead)
            self._plain_bounds = (self._calibration(0.0) if self.spec.pair_lead > 0.0
                                  and c.pair_backstop else None)
            self._calibrated_for = key
        # shields.rows.stage: the paper's pair row beside the bow points' (this scenario's spec)
        self.backstop = (None if self._plain_bounds is None else
                         (replace(self.spec, pair_lead=0.0), self._plain_bounds))

    def _calibration(self, pair_lead: float) -> LipschitzBounds:
        m, c, scenario = self.model, self.config, self.model.scenario
        radius = 5.0 * np.ceil(scenario.fov_radius / 5.0)
        return cached_calibration(
            scenario.safety_distance, radius, scenario.fov_half_angle, scenario.keep_off,
            self.spec.view_decel, pair_lead, self.spec.view_munk, m.vessel, m.gamma, self.gain,
            c.sigma, self.domain, c.calibration_samples, c.seed, c.lipschitz_safety, m.eps,
            m.dt, self.spec.uniform_current)

    def reset(self) -> None:
        """Forget solver state (warm starts), so that a seed replays bit for bit."""
        self._sessions = {False: SolverSessions(), True: SolverSessions()}  # by .elastic

    @property
    def daqp_session(self):
        """The daqp session of the plain (not elastic) QPs (``shields.solve.sessions``)."""
        return self._sessions[False].daqp

    def sessions_of(self, structure: QPStructure) -> SolverSessions:
        """The solver sessions of ``structure``'s family (plain or elastic)."""
        return self._sessions[structure.elastic]

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state.pop("_sessions", None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.reset()

    # -- the pipeline -------------------------------------------------------------------------
    def rows(self, x_hat: np.ndarray, layout: BarrierLayout | None = None
             ) -> tuple[Rows, BarrierTerms, ClfTerms, dict]:
        """Terms of every row of ``layout`` (default: the strategy's at ``x_hat``) at ``x_hat``
        and the margins used (``shields.rows.margins``)."""
        lay = self.strategy.layout(x_hat) if layout is None else layout
        return self.rows_of(self.rows_stage(lay)(x_hat))  # shields.rows.stage: one compiled call

    def rows_stage(self, layout: BarrierLayout) -> RowsStage:
        """The compiled rows stage of ``layout`` (packed again for a new layout or
        calibration)."""
        stage = self._rows_stage
        if stage is None or stage.layout is not layout or stage.bounds is not self.bounds:
            m, c, a = self.model, self.config, self._clf_args
            stage = self._rows_stage = RowsStage(
                self.spec, layout, m.vessel, m.gamma, self.gain, c.sigma, m.eps, m.dt,
                self.domain, self.bounds, c.margin == "full", c.sampled_data,
                (a[0], a[2], a[3], a[4]), self.backstop,
                c.lipschitz_safety if c.view_margin == "local" else 0.0,
                (c.reverse_for(m.eps), c.reverse_gain))
        return stage

    def rows_of(self, stage_out: tuple) -> tuple[Rows, BarrierTerms, ClfTerms, dict]:
        """:meth:`rows` from the rows stage's result (``RowsStage.__call__``)."""
        (terms, clf, cbf_rhs, h_bar_hat, certified_margin, s, qp_margin, h_hat,
         level, paper_rows, floor) = stage_out
        goal = fixed_time_clf_rows(clf, *self._clf_args, paper_rows=paper_rows)
        rows = Rows(clf_lg=goal.lg, clf_rhs=goal.rhs, v_hat=goal.v_hat, cbf_lg=terms.lg_h_bar,
                    cbf_rhs=cbf_rhs, h_bar_hat=h_bar_hat, clf_curvature=goal.curvature,
                    clf_points=goal.points, surge_floor=floor)
        extra = {"certified_margin": certified_margin, "s": s, "qp_margin": qp_margin,
                 "h_hat": h_hat, "in_domain": level <= 1.0}
        return rows, terms, clf, extra

    def _solve(self, rows: Rows, proposal: np.ndarray, structure: QPStructure,
               plain: SolveResult | None = None) -> tuple[SolveResult, float]:
        """Assemble and solve (``plain``: the answer of the same rows without elastic
        variables, ``shields.solve.solver.solve``); also returns the assembly's wall time."""
        start = time.perf_counter()
        problem = assemble(rows, proposal, self.model.action_scale, structure, self.weights)
        assembly = time.perf_counter() - start
        solver = resolve_solver(self.config.solver, structure.n_vars,
                                structure.n_cut_rows > 0 and structure.elastic,
                                self.strategy.block_diagonal)
        sessions = self.sessions_of(structure)
        result = solve(problem, solver, self.config.residual_tol, sessions.get(solver), plain)
        return self.second_opinion(result, problem, solver, sessions), assembly

    def second_opinion(self, result: SolveResult, problem, solver: str, sessions
                       ) -> SolveResult:
        """``result``, or piqp's answer where the size heuristic's pick (daqp under
        ``solver="auto"``) failed on a finite QP."""
        if not result.ok and result.status != "nan_input" and solver == "daqp" \
                and self.config.solver == "auto":
            second = solve(problem, "piqp", self.config.residual_tol, sessions.piqp)
            result = replace(second, solver_time=second.solver_time + result.solver_time,
                             message=f"{solver}: {result.status}; piqp: {second.message}")
        return result

    def filter(self, x_hat: np.ndarray, proposal: np.ndarray,
               previous: np.ndarray | None = None) -> tuple[np.ndarray, StepReport]:
        """Applied normalized joint action (N, 2) for a proposed one, and the step's report;
        with the ``previous`` step's applied action the report's ``reversal`` is set
        (``shields.report.reversal``)."""
        m, c, plan = self.model, self.config, self.strategy
        clock = time.perf_counter
        t0 = clock()
        self.layout = lay = plan.layout(x_hat)
        self.structure, self.elastic_structure = plan.structures(lay)
        s = self.structure
        fast = first_solve(self, x_hat, proposal, lay, s, previous)  # shields.fast_path
        if fast is not None and fast[0] == "done":
            (_, applied, d1, dk, elastic, certified, flips, h_hat, h_bar_hat, v, v_hat,
             assembly, solver_time, t1, t2, t3) = fast
            return applied, self._report(
                proposal, applied, d1, dk, h_hat, h_bar_hat, v, v_hat, "solved", "", "none",
                elastic, s.n_clf_rows, certified, flips,
                (t0, t1, t2, t3, assembly, solver_time))
        if fast is not None:  # it got as far as a failed first solve: from there, as staged
            (rows, terms, clf, extra), result, assembly, t1 = fast[1:]
        else:
            rows, terms, clf, extra = self.rows(x_hat, lay)
            t1 = clock()
            result, assembly = self._solve(plan.qp_rows(rows, lay, proposal), proposal, s)
        stage, message, solver_time = "none", result.message, result.solver_time
        if not result.ok and result.status != "nan_input" and c.fallback != "brake":
            if c.fallback == "elastic":
                s, retry = self.elastic_structure, rows
            else:  # "relaxed": the rows without their margins
                retry = replace(rows, cbf_rhs=rows.cbf_rhs + extra["qp_margin"])
            retry = plan.qp_rows(retry, lay, proposal)
            second, more = self._solve(retry, proposal, s,
                                       result if c.fallback == "elastic" else None)
            assembly += more
            message = f"{result.message}; {c.fallback} QP: {second.status} {second.message}"
            solver_time += second.solver_time
            stage, result = c.fallback, second
            again = plan.retry_rows(retry, result.z, s, lay) if result.ok else None
            if again is not None:  # decentralized: partners take over relaxed shares
                third, more = self._solve(again, proposal, s, result)  # lends unmoved
                assembly += more
                solver_time += third.solver_time
                message += f"; shares moved: {third.status} {third.message}"
                result = third if third.ok else result
                plan.accept_retry(third.ok)
        cluster = 0.0
        if result.ok:
            answer = plan.unpack(result.z, s, lay)
            refined = plan.resolve(rows, lay, proposal, answer, self.weights) \
                if stage == "elastic" else None
            if refined is not None:  # decentralized: neighbourhoods re-solved jointly
                answer, cluster = refined.answer, refined.wall_time
                message += f"; {refined.message}"
                solver_time += refined.solver_time
        t2 = clock()
        elastic = np.zeros(s.n_clf_rows + lay.n_barriers)
        if result.ok:
            applied, d1, dk, elastic = answer
            if not c.slack_gain:
                dk = np.full(lay.n_barriers, c.cbf_gain)
            applied, elastic, certified = clip_and_certify(  # elastic noise is not a row
                applied, elastic, RELAXED_TOL, terms.lf_h_bar, terms.lg_h_bar,
                terms.push_h_bar, extra["certified_margin"], extra["s"], extra["h_hat"], dk,
                m.action_scale, extra["in_domain"], lay.agent_a, lay.agent_b, lay.has_b, m.dt)
        else:
            stage = "brake"
            applied = braking_action(x_hat)
            d1, dk = np.full(lay.n_agents, np.nan), np.full(lay.n_barriers, np.nan)
            certified = np.zeros(lay.n_barriers, dtype=bool)
        t3 = clock()
        return applied, self._report(
            proposal, applied, d1, dk, extra["h_hat"], rows.h_bar_hat, clf.v, rows.v_hat,
            result.status, message.strip(), stage, elastic, s.n_clf_rows, certified,
            None if previous is None else reversal(previous, applied),
            (t0, t1, t2, t3, assembly, solver_time), cluster)

    @staticmethod
    def _report(proposal, applied, d1, dk, h_hat, h_bar_hat, v, v_hat, status, message, stage,
                elastic, n_clf_rows, certified, flips, clocks, cluster: float = 0.0
                ) -> StepReport:
        """The step's report (``flips``: its ``reversal``); ``clocks``: ``(t0, t1, t2, t3,
        assembly, solver_time)``: start, rows done, solve done, certificate done, the
        assembly's and the solver's time; ``cluster``: the neighbourhood re-solve's wall time
        (within ``solve``; ``shields.strategies.cluster``)."""
        t0, t1, t2, t3, assembly, solver_time = clocks
        return StepReport.of(  # every field, in order
            proposal, applied, d1, dk, h_hat, h_bar_hat, v, v_hat, status, message, stage,
            elastic, n_clf_rows, certified, flips,
            {"rows": t1 - t0, "assembly": assembly, "solve": t2 - t1 - assembly,
             "certify": t3 - t2, "solver": solver_time, "filter": t3 - t0,
             "cluster": cluster})
