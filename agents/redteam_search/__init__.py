"""Red-team search for counterexamples to the shield's per-step certificate
(``shields.certificate``): near-boundary estimates (``sampling``), the worst true state and
current over the held step (``worst_case``), the run over random scenarios and margins
(``search``) and its table and JSON (``report``)."""

from agents.redteam_search.search import (
    QUICK,
    RedTeamConfig,
    make_env,
    replay_counterexample,
    run_cell,
)

__all__ = ["QUICK", "RedTeamConfig", "make_env", "replay_counterexample", "run_cell"]
