"""What the shield does when the QP is infeasible or its solve fails (SPEC §3 "Failure").

The chain, most specific first:

1. ``elastic`` (default): the same QP with one non-negative elastic variable ``e_r`` per row
   (``G z - e <= h``) under a large exact penalty ``w_l e + 1/2 w_q e^2``. Rows that can be met
   keep ``e_r = 0`` (the linear weight exceeds any multiplier the rows need), so only the rows
   that must give are relaxed, by the least amount; agents that share no relaxed row keep their
   QP answer. The relaxed rows and amounts are reported. Every margin is kept, except on the
   barrier rows already outside their robust sets (``h_bar_hat > 0``, recovering, where no
   guarantee is left to keep): those take the ``paper`` margin's rows (:func:`elastic_rows`),
   so that a recovery asks for what the inputs can give instead of being relaxed wholesale
   (with every margin kept, a pair that starts between the paper's set and the bounds' set can
   have margins beyond its authority for the whole episode: relaxed on every step, it closes
   until the vessels touch).
2. ``relaxed``: the same rows without their margins (sampled-data, and in ``"full"`` mode the
   Lipschitz ones) — the previous behaviour, kept as an option.
3. ``brake``: surge and yaw rate driven to zero (:func:`braking_action`): the last resort, used
   when no QP answer can be had at all (NaN input, solver error).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from shields.rows.stage import Rows, StepRows


def braking_action(x_hat: np.ndarray, speed_scale: float = 0.2) -> np.ndarray:
    """Backup control: surge force and yaw moment opposing the estimated ``u`` and ``r``."""
    return np.clip(-np.nan_to_num(x_hat[:, [3, 5]]) / speed_scale, -1.0, 1.0)


def elastic_rows(rows: Rows, step: StepRows) -> Rows:
    """The elastic QP's rows (module docstring): ``rows`` without the reverse-speed limit (a
    viability aid gives way before any safety row), the barrier rows outside their robust sets
    with the ``paper`` margin's right-hand side and ``h_bar_hat``."""
    out = step.h_bar_hat > 0.0
    if not out.any():
        return replace(rows, surge_floor=None)
    return replace(rows, surge_floor=None,
                   cbf_rhs=np.where(out, rows.cbf_rhs + step.qp_margin - step.paper_margin,
                                    rows.cbf_rhs),
                   h_bar_hat=np.where(out, step.paper_h_bar_hat, rows.h_bar_hat))


#: Elastic amounts below this are numerical noise, not a relaxed row (reported as 0).
RELAXED_TOL = 1e-7

