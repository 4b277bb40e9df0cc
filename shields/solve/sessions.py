"""Solver sessions: a QP solver set up once per QP structure and then only updated (the sparsity
pattern of the assembled QP, ``shields.solve.qp.QPStructure.pattern``, never changes between steps).

- :class:`PiqpSession`: piqp's own sparse API, about a third of qpsolvers' cost on small QPs.
- :class:`DaqpSession`: daqp's ``Model`` on the dense QP, warm-started from the previous step's
  active set (the next step's QP is close to the last one: measured at N = 4, 6 daqp
  iterations instead of 17, 3.6 us instead of 8.9 us of daqp's own time). A warm solve that
  does not end optimal is solved again from scratch by :func:`daqp_direct`, the reference path,
  so that a status (infeasible, ...) never depends on the warm start.

Both return ``(x or None, the solver's own run time in s)``; ``shields.solve.solver.solve`` checks
the answer. ``reset()`` forgets the set-up problem and its warm start (a seed replays bit for bit).

A pickled or copied session continues bit for bit: a :class:`DaqpSession` saves its last
problem and the active set of its last answer (from its duals) and sets daqp up again from them,
which is the state daqp's own update starts the next solve from; a :class:`PiqpSession` sets
small QPs up afresh at every solve (larger ones: see its docstring).
"""

from __future__ import annotations

import numpy as np

from shields.solve.checks import DAQP_INF, dense_data
from shields.solve.qp import QPProblem

#: daqp's constraint-state flags (its ``sense`` array): in the working set, at its lower bound.
ACTIVE, LOWER = 1, 2
#: Tight tolerances for piqp (its defaults are too loose for a safety filter).
PIQP_SETTINGS = {"eps_abs": 1e-9, "eps_rel": 1e-9, "eps_duality_gap_abs": 1e-9,
                 "eps_duality_gap_rel": 1e-9, "compute_timings": True}


class PiqpSession:
    """piqp through its own API, sparse (module docstring). piqp's answer after an update
    depends on the problems it solved before (measured: 5e-14 apart from a fresh set-up), so a
    QP of at most ``FRESH_MAX_VARS`` variables (the small QPs, where piqp is only the second
    opinion and the fallback's solver) is set up afresh at every solve: its answer depends on
    that QP alone, and a copied session continues bit for bit. A larger QP (piqp the main solver)
    is updated in place, the faster path; a copy of it is set up again on its next solve and
    continues within solver precision, not bit for bit."""

    def __init__(self) -> None:
        self._solver = None
        self._structure = None

    def __call__(self, problem: QPProblem) -> tuple[np.ndarray | None, float]:
        import piqp

        s = problem.structure
        if self._structure is not s:
            self._matrices(problem)
        self._p.data[:] = problem.p_diag  # same pattern: the values refilled in place
        self._g.data[:] = problem.g_values[self._perm]
        if self._solver is None or s.n_vars <= FRESH_MAX_VARS:
            self._setup(problem)
        else:
            self._solver.update(P=self._p, c=problem.q, G=self._g, h_u=problem.h,
                                x_l=problem.lb, x_u=problem.ub)
        status = self._solver.solve()
        result = self._solver.result
        found = status == piqp.PIQP_SOLVED
        return (result.x.copy() if found else None), float(result.info.run_time)

    def _matrices(self, problem: QPProblem) -> None:
        """The sparse cost and row matrices of ``problem``'s structure, refilled per solve."""
        import scipy.sparse as sp

        self._p = sp.diags(problem.p_diag, format="csc")
        self._g = problem.g_sparse()
        self._perm = problem.structure.csc_order[2]
        self._structure = problem.structure

    def _setup(self, problem: QPProblem) -> None:
        import piqp

        self._solver = piqp.SparseSolver()
        for key, value in PIQP_SETTINGS.items():
            setattr(self._solver.settings, key, value)
        self._solver.setup(self._p, problem.q, G=self._g, h_u=problem.h, x_l=problem.lb,
                           x_u=problem.ub)

    def reset(self) -> None:
        self._solver = None

    def __getstate__(self) -> dict:  # piqp's solver is set up again on the next solve
        return {"_solver": None, "_structure": None}


#: QPs of at most this many variables are set up afresh at every piqp solve (``PiqpSession``):
#: ``shields.solve.solver.DAQP_MAX_VARS``, below which daqp is the main solver.
FRESH_MAX_VARS = 100


def daqp_direct(problem: QPProblem) -> tuple[np.ndarray | None, float]:
    """daqp through ``daqp.solve`` on the dense QP from scratch: the variable bounds as its
    simple bounds, the rows below them."""
    import daqp

    n = problem.structure.n_vars
    g = problem.g_dense()
    upper = np.concatenate([problem.ub, problem.h])
    lower = np.concatenate([problem.lb, np.full(len(problem.h), -np.inf)])
    upper, lower = np.minimum(upper, DAQP_INF), np.maximum(lower, -DAQP_INF)
    x, _, exitflag, info = daqp.solve(np.diag(problem.p_diag), problem.q, g, upper, lower,
                                      np.zeros(n + len(problem.h), dtype=np.int32))
    found = exitflag == 1
    return (np.asarray(x, dtype=float).copy() if found else None), _daqp_time(info)


class DaqpSession:
    """daqp's ``Model`` on the dense QP, warm-started (module docstring). Its dense constraint
    matrix and bound vectors are buffers of this session, refilled in place each step; the
    Hessian (``p_diag``, constant for one structure and its weights) is set up once."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self._model = None
        self._structure = None
        self._p_diag = None
        self._last = None  # (q, lam) of the last optimal solve: the warm state (__getstate__)
        self.warm_failures = 0  # warm solves that did not end optimal (then solved cold)

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_model"] = None
        if self._model is None:
            state["_last"] = None
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        if self._last is not None:  # daqp set up on the last problem, at its active set
            import daqp

            q, lam = self._last
            sense = np.where(lam != 0.0, ACTIVE, 0) | np.where(lam < 0.0, LOWER, 0)
            model = daqp.Model()
            model.setup(np.diag(self._p_diag), q, self._a, self._upper, self._lower,
                        sense.astype(np.int32))
            self._model = model

    def __call__(self, problem: QPProblem) -> tuple[np.ndarray | None, float]:
        if problem.loaded is self:  # shields.solve.qp.assemble wrote its dense form here
            return self.solve_loaded(problem)
        s = problem.structure
        if not self.ready(s, problem.p_diag):
            return self._setup(problem)
        rows, cols = s.pattern
        dense_data(rows, cols, problem.g_values, problem.h, problem.lb, problem.ub,
                   self._a, self._upper, self._lower)
        return self.solve_loaded(problem)

    def ready(self, structure, p_diag: np.ndarray) -> bool:
        """Whether the model is set up for ``structure`` and this Hessian (then a step only
        refills :meth:`buffers_for` and calls :meth:`solve_loaded`)."""
        return self._model is not None and self._structure is structure and (
            self._p_diag is p_diag or np.array_equal(self._p_diag, p_diag))

    def buffers_for(self, structure, p_diag: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """``(A, upper, lower)``, the buffers :meth:`solve_loaded` reads, where the model is
        :meth:`ready` for ``structure`` and this Hessian (``shields.solve.qp.assemble`` writes
        the step's dense data into them), else None."""
        if self._structure is not structure or self._model is None or (
                self._p_diag is not p_diag and not np.array_equal(self._p_diag, p_diag)):
            return None  # not ready (as :meth:`ready`)
        return self._a, self._upper, self._lower

    def solve_loaded(self, problem: QPProblem) -> tuple[np.ndarray | None, float]:
        """The warm solve of ``problem`` whose dense data the buffers of :meth:`buffers_for`
        already hold (the model :meth:`ready` for it); a warm solve that does not end optimal is
        solved from scratch (module docstring)."""
        self._model.update(f=problem.q, A=self._a, bupper=self._upper, blower=self._lower)
        x, _, exitflag, info = self._model.solve()
        if exitflag == 1:  # x: a new float64 array of daqp's own, no copy needed
            self._last = problem.q, info["lam"]
            return x, info["solve_time"]
        self.warm_failures += 1
        x, cold_time = daqp_direct(problem)  # the reference path decides the status
        self._model = None  # and the next step starts from a fresh set-up
        return x, _daqp_time(info) + cold_time

    def _setup(self, problem: QPProblem) -> tuple[np.ndarray | None, float]:
        import daqp

        s = problem.structure
        self._a = np.zeros((s.n_rows, s.n_vars))
        self._upper, self._lower = np.empty(s.n_vars + s.n_rows), np.empty(s.n_vars + s.n_rows)
        rows, cols = s.pattern
        dense_data(rows, cols, problem.g_values, problem.h, problem.lb, problem.ub, self._a,
                   self._upper, self._lower)
        model = daqp.Model()
        model.setup(np.diag(problem.p_diag), problem.q, self._a, self._upper, self._lower,
                    np.zeros(s.n_vars + s.n_rows, dtype=np.int32))
        x, _, exitflag, info = model.solve()
        if exitflag != 1:  # as from scratch: the reference path decides
            x, cold_time = daqp_direct(problem)
            return x, _daqp_time(info) + cold_time
        self._model, self._structure, self._p_diag = model, s, problem.p_diag
        self._last = problem.q, info["lam"]
        return np.array(x, dtype=float), _daqp_time(info)


class SolverSessions:
    """The sessions of one family of QPs (the filter keeps one for its plain QPs and one for
    their elastic twins): :meth:`get` gives the session of a solver name, or None."""

    def __init__(self) -> None:
        self.piqp, self.daqp = PiqpSession(), DaqpSession()

    def get(self, solver: str):
        return self.daqp if solver == "daqp" else self.piqp if solver == "piqp" else None

    def reset(self) -> None:
        self.piqp.reset()
        self.daqp.reset()


def _daqp_time(info) -> float:
    return float(info.get("solve_time", np.nan)) if isinstance(info, dict) else np.nan
