"""shields: the robust CBF-FxT-CLF QP shield (Garg & Panagou) for any proposed joint action.

Dataflow of one step (``filter.SafetyFilter``, no PettingZoo): ``rd2`` (barrier and CLF terms
at x_hat) -> ``clf`` and ``margins`` (the rows) -> ``qp`` (assembly) -> ``solver`` (piqp /
daqp sessions, ``sessions``; the block solver; qpsolvers) -> ``fallback`` -> ``certificate`` ->
``report``; ``wrapper.Shield`` is the thin PettingZoo parallel wrapper around it.
"""

from shields.config import ShieldConfig
from shields.fallback import braking_action
from shields.filter import FilterModel, SafetyFilter
from shields.report import FLAT_KEYS, StepReport
from shields.wrapper import Shield

__all__ = ["FLAT_KEYS", "FilterModel", "SafetyFilter", "Shield", "ShieldConfig", "StepReport",
           "braking_action"]
