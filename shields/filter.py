"""The filter core: ``SafetyFilter(model, config).filter(x_hat, proposal) -> (applied, report)``.

It knows no PettingZoo. One call runs the pipeline, each stage a function of its own module
over named structures, the same in every mode and at every size:

1. rows at ``x_hat``: ``shields.rows.stage.RowsStage`` -> ``StepRows`` (barrier and CLF terms,
   margins, bounds over the eps-ball; one compiled call);
2. the QP: the strategy's rows (``shields.strategies``) -> ``shields.solve.qp.assemble`` ->
   ``QPProblem``;
3. the solve: ``shields.solve.solver.solve_with`` -> ``SolveResult``;
4. the fallback where it failed (``shields.fallback``: the elastic QP, the rows without their
   margins, braking), through stages 2-3 again;
5. the certificate: ``shields.certificate.certify`` -> ``Certified``;
6. the report: ``shields.report.StepReport``.

The options are those of :class:`shields.resolved.ResolvedShield`, resolved once per model
from the :class:`shields.config.ShieldConfig` (:attr:`SafetyFilter.resolved`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from marine_env.disturbances import UNIFORM_CURRENTS
from marine_env.safety import BarrierLayout
from marine_env.scenarios import Scenario
from marine_env.vessel import VesselParams
from shields.certificate import certify, reversal
from shields.config import ShieldConfig
from shields.fallback import braking_action, elastic_rows
from shields.report import StepReport
from shields.resolved import ResolvedShield, resolve_for
from shields.rows.lipschitz import (
    CalibrationCase,
    LipschitzBounds,
    SafetyDomain,
    cached_calibration,
)
from shields.rows.stage import RowsStage, StepRows
from shields.solve.qp import QPStructure, Rows, Weights, assemble
from shields.solve.sessions import SolverSessions
from shields.solve.solver import SolveResult, resolve_solver, solve_with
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
    current: str = ""  # the current model's name (``marine_env.disturbances``), for messages

    @classmethod
    def from_env(cls, env) -> FilterModel:
        """The read-only model exposed by ``marine_env.MarineVehiclesEnv``."""
        return cls(env.scenario, env.vessel, env.gamma, env.eps, env.dt, env.layout,
                   env.action_scale, env.config.current in UNIFORM_CURRENTS, env.config.current)


def weights_of(r: ResolvedShield) -> Weights:
    """The QP's cost weights and gain bounds (``shields.solve.qp.Weights``) of ``r``."""
    return Weights(action=r.action_weight, clf_slack=r.clf_slack_weight,
                   clf_slack_linear=r.clf_slack_linear, cbf_slack=r.cbf_slack_weight,
                   cbf_gain=r.cbf_gain, elastic=r.elastic_weight,
                   elastic_linear=r.elastic_linear, elastic_priority=r.elastic_priority,
                   elastic_clf_priority=r.elastic_clf_priority, gain_max=r.gain_max,
                   recovery_gain=r.recovery_gain)


class SafetyFilter:
    """Robust CBF-FxT-CLF QP filter of a joint action (module docstring). Picklable: a copy
    continues bit for bit, the solvers' warm state included (``shields.solve.sessions``)."""

    def __init__(self, model: FilterModel, config: ShieldConfig) -> None:
        if not isinstance(config, ShieldConfig):
            raise TypeError(f"SafetyFilter(config={config!r}): expected a ShieldConfig")
        self.config = config
        self.domain = SafetyDomain.for_vessel(model.vessel)
        self.bounds: LipschitzBounds | None = None
        self.set_model(model)

    # -- model and constants ------------------------------------------------------------------
    def set_model(self, model: FilterModel) -> None:
        """Use ``model`` (e.g. a new random scenario after reset): the options resolved for it,
        its strategy, structures and constants."""
        self.model = model
        self.resolved = r = resolve_for(self.config, model)
        vessel, braking = model.vessel, r.view_barrier == "braking"
        decel = r.view_decel * vessel.tau_r_max / vessel.m33
        munk = abs(vessel.m11 - vessel.m22) / vessel.tau_r_max  # the Munk moment's share
        self.spec = replace(model.scenario.safety,  # what the rows use (shields.rows.rd2)
                            view_decel=decel if braking else 0.0,
                            view_munk=munk * r.view_munk if braking else 0.0,
                            pair_lead=r.pair_lead, uniform_current=r.uniform_current)
        self.strategy = make_strategy(model, r)  # shields.strategies: by the mode
        self.layout = model.layout  # the barriers of the last step (decentralized: its pairs)
        self.structure, self.elastic_structure = self.strategy.structures(
            self.strategy.layout(model.scenario.initial_states))
        self.weights = weights_of(r)
        self._rows_stage: RowsStage | None = None  # packed per layout and calibration
        self._solvers: dict = {}  # id -> (structure, solver, sessions, dense session)
        self.bounds = self._calibration()
        self.reset()

    @property
    def gain(self) -> float:
        """``k`` in ``h_bar = L_f h + ... + k h`` (eq. h rel deg 2), as resolved."""
        return self.resolved.h_bar_gain

    def _calibration(self) -> LipschitzBounds:
        """Constants for this scenario (``shields.rows.lipschitz``). They do not depend on
        ``R`` itself (it only shifts ``h_R``), only on the range of radii sampled, so ``R`` is
        rounded up to 5 m and random scenarios share one calibration."""
        m, r, spec = self.model, self.resolved, self.spec
        return cached_calibration(CalibrationCase(
            safety_distance=spec.safety_distance, fov_radius=5.0 * np.ceil(spec.fov_radius / 5.0),
            fov_half_angle=spec.fov_half_angle, keep_off=spec.keep_off,
            view_decel=spec.view_decel, pair_lead=spec.pair_lead, view_munk=spec.view_munk,
            uniform_current=spec.uniform_current, vessel=m.vessel, gamma=m.gamma,
            gain=r.h_bar_gain, sigma=r.sigma, domain=self.domain, samples=r.calibration_samples,
            seed=r.seed, safety=r.lipschitz_safety, eps=m.eps, dt=m.dt))

    def reset(self) -> None:
        """Forget solver state (warm starts), so that a seed replays bit for bit."""
        self._sessions = {False: SolverSessions(), True: SolverSessions()}  # by .elastic
        self._solvers = {}

    def sessions_of(self, structure: QPStructure) -> SolverSessions:
        """The solver sessions of ``structure``'s family (plain or elastic)."""
        return self._sessions[structure.elastic]

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_solvers"] = {}  # keyed by id: rebuilt on the next solve, on the same sessions
        return state

    # -- the stages ---------------------------------------------------------------------------
    def rows(self, x_hat: np.ndarray, layout: BarrierLayout | None = None) -> StepRows:
        """Stage 1: every row term of ``layout`` (default: the strategy's at ``x_hat``) at
        ``x_hat``."""
        lay = self.strategy.layout(x_hat) if layout is None else layout
        return self.rows_stage(lay)(x_hat)

    def rows_stage(self, layout: BarrierLayout) -> RowsStage:
        """The compiled rows stage of ``layout`` (packed again for a new layout or
        calibration)."""
        stage = self._rows_stage
        if stage is None or stage.layout is not layout or stage.bounds is not self.bounds:
            m, r = self.model, self.resolved
            g1, g2 = r.fxt_exponents
            sampled = (r.clf_horizon, m.action_scale, m.vessel.input_gain, r.clf_grid)
            stage = self._rows_stage = RowsStage(
                self.spec, layout, m.vessel, gamma=m.gamma, gain=r.h_bar_gain, sigma=r.sigma,
                eps=m.eps, dt=m.dt, domain=self.domain, bounds=self.bounds,
                margin=r.margin, margin_share=r.margin_share, sampled_data=r.sampled_data,
                clf_constants=(self.spec.goal_level, r.fxt_gain, g1, g2),
                sampled=sampled if r.clf and r.clf_row == "sampled" else None,
                view_local=r.lipschitz_safety, reverse=(r.reverse_speed, r.reverse_gain))
        return stage

    def solve(self, rows: Rows, proposal: np.ndarray, structure: QPStructure,
              plain: SolveResult | None = None) -> tuple[SolveResult, float]:
        """Stages 2-3: the QP of ``rows`` assembled and solved (``plain``: the answer of the
        same rows without elastic variables, ``shields.solve.solver.solve``); also the
        assembly's wall time."""
        plan = self._solvers.get(id(structure))
        if plan is None or plan[0] is not structure:  # its solver and sessions, decided once
            solver = resolve_solver(self.resolved.solver, structure.n_vars,
                                    structure.n_cut_rows > 0 and structure.elastic,
                                    self.strategy.block_diagonal)
            sessions = self.sessions_of(structure)
            plan = self._solvers[id(structure)] = (  # holds the structure: its id stays
                structure, solver, sessions, sessions.get(solver),
                sessions.daqp if solver == "daqp" else None)
        _, solver, sessions, session, dense = plan
        start = time.perf_counter()
        problem = assemble(rows, proposal, self.model.action_scale, structure, self.weights,
                           dense)
        assembly = time.perf_counter() - start
        r = self.resolved
        return solve_with(problem, solver, r.solver, r.residual_tol, sessions, plain,
                          session), assembly

    # -- the pipeline -------------------------------------------------------------------------
    def filter(self, x_hat: np.ndarray, proposal: np.ndarray,
               previous: np.ndarray | None = None) -> tuple[np.ndarray, StepReport]:
        """Applied normalized joint action (N, 2) for a proposed one, and the step's report;
        with the ``previous`` step's applied action the report's ``reversal`` is set
        (``shields.certificate.reversal``)."""
        m, r, plan = self.model, self.resolved, self.strategy
        clock = time.perf_counter
        t0 = clock()
        self.layout = lay = plan.layout(x_hat)
        self.structure, self.elastic_structure = plan.structures(lay)
        s = self.structure
        step = self.rows_stage(lay)(x_hat)
        t1 = clock()
        rows = step.qp
        result, assembly = self.solve(plan.qp_rows(rows, lay, proposal), proposal, s)
        stage, message, solver_time = "none", result.message, result.solver_time
        if result.status != "solved" and result.status != "nan_input" and r.fallback != "brake":
            # the reverse-speed limit (a viability aid, shields.rows.speed_limit) gives way
            # before any safety row does: no fallback keeps it
            if r.fallback == "elastic":
                s, retry = self.elastic_structure, elastic_rows(rows, step)
            else:  # "relaxed": the rows without their margins
                retry = replace(rows, cbf_rhs=rows.cbf_rhs + step.qp_margin, surge_floor=None)
            retry = plan.qp_rows(retry, lay, proposal)
            second, more = self.solve(retry, proposal, s,
                                      result if r.fallback == "elastic" else None)
            assembly += more
            message = f"{result.message}; {r.fallback} QP: {second.status} {second.message}"
            solver_time += second.solver_time
            stage, result = r.fallback, second
            again = plan.retry_rows(retry, result.z, s, lay) if result.status == "solved" \
                else None
            if again is not None:  # decentralized: partners take over relaxed shares
                third, more = self.solve(again, proposal, s, result)  # lends unmoved blocks
                assembly += more
                solver_time += third.solver_time
                message += f"; shares moved: {third.status} {third.message}"
                result = third if third.ok else result
                plan.accept_retry(third.ok)
        cluster = 0.0
        solved = result.status == "solved"
        if solved:
            answer = plan.unpack(result.z, s, lay)
            refined = plan.resolve(rows, lay, proposal, answer, self.weights) \
                if stage == "elastic" else None
            if refined is not None:  # decentralized: neighbourhoods re-solved jointly
                answer, cluster = refined.answer, refined.wall_time
                message += f"; {refined.message}"
                solver_time += refined.solver_time
        t2 = clock()
        if solved:
            actions, d1, dk, elastic = answer
            if not r.slack_gain:
                dk = np.full(lay.n_barriers, r.cbf_gain)
            applied, elastic, certified, flips = certify(  # elastic noise is not a row
                actions, elastic, dk, step, lay, m.action_scale, m.dt, previous)
        else:
            stage = "brake"
            applied = braking_action(x_hat)
            d1, dk = np.full(lay.n_agents, np.nan), np.full(lay.n_barriers, np.nan)
            elastic = np.zeros(s.n_clf_rows + lay.n_barriers)
            certified = np.zeros(lay.n_barriers, dtype=bool)
            flips = None if previous is None else reversal(previous, applied)
        t3 = clock()
        return applied, StepReport.of(
            proposed=proposal, applied=applied, delta_clf=d1, delta_cbf=dk, h_hat=step.h_hat,
            h_bar_hat=step.h_bar_hat, v=step.v, v_hat=step.qp.v_hat, status=result.status,
            message=message.strip(), fallback=stage, elastic=elastic,
            n_clf_rows=s.n_clf_rows, certified_barrier=certified, reversal=flips,
            timings={"rows": t1 - t0, "assembly": assembly, "solve": t2 - t1 - assembly,
                     "certify": t3 - t2, "solver": solver_time, "filter": t3 - t0,
                     "cluster": cluster}, resolved=r)
