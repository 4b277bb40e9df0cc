"""shields: the robust CBF-FxT-CLF QP shield (Garg & Panagou) for any proposed joint action.

Dataflow: ``rd2`` (barrier and CLF terms at x_hat) -> ``qp`` (assembly) -> ``solver`` (qpsolvers)
-> ``report`` (info) -> ``wrapper.Shield`` (the PettingZoo parallel wrapper).
"""

from shields.config import ShieldConfig
from shields.report import FLAT_KEYS, StepReport
from shields.wrapper import Shield, braking_action

__all__ = ["FLAT_KEYS", "Shield", "ShieldConfig", "StepReport", "braking_action"]
