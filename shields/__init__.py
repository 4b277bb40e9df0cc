"""shields: the robust CBF-FxT-CLF QP shield (Garg & Panagou) for any proposed joint action.

Dataflow of one step (``filter.SafetyFilter``, no PettingZoo), over the options of
``resolved.ResolvedShield``: ``rows.stage`` (``rows.rd2`` barrier and CLF Lie terms at x_hat;
``rows.clf`` and ``rows.margins`` the rows; one compiled call -> ``StepRows``) -> the mode's
rows (``strategies``) -> ``solve.qp`` (assembly -> ``QPProblem``) -> ``solve.solver`` (warm
daqp / piqp sessions, ``solve.sessions``; the block solvers; qpsolvers -> ``SolveResult``) ->
``fallback`` -> ``certificate`` (``Certified``) -> ``report`` (``StepReport``);
``wrapper.Shield`` is the thin PettingZoo parallel wrapper around it,
``vector_wrapper.VectorShield`` the same over a batched env (``marine_env.vector_env``).
"""

from marine_env import __version__
from shields.config import ShieldConfig
from shields.fallback import braking_action
from shields.filter import FilterModel, SafetyFilter
from shields.report import FLAT_KEYS, StepReport
from shields.resolved import ResolvedShield, resolve
from shields.vector_wrapper import VectorShield
from shields.wrapper import Shield

__all__ = ["FLAT_KEYS", "FilterModel", "ResolvedShield", "SafetyFilter", "Shield", "ShieldConfig",
           "StepReport", "VectorShield", "__version__", "braking_action", "resolve"]
