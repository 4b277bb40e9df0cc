"""What the shield does when the QP is infeasible or its solve fails (SPEC §3 "Failure").

The chain, most specific first:

1. ``elastic`` (default): the same QP, every margin kept, with one non-negative elastic variable
   ``e_r`` per row (``G z - e <= h``) under a large exact penalty ``w_l e + 1/2 w_q e^2``. Rows that
   can be met keep ``e_r = 0`` (the linear weight exceeds any multiplier the rows need), so only
   the rows that must give are relaxed, by the least amount; agents that share no relaxed row
   keep their QP answer. The relaxed rows and amounts are reported.
2. ``relaxed``: the same rows without their margins (sampled-data, and in ``"full"`` mode the
   Lipschitz ones) — the previous behaviour, kept as an option.
3. ``brake``: surge and yaw rate driven to zero (:func:`braking_action`): the last resort, used
   when no QP answer can be had at all (NaN input, solver error).
"""

from __future__ import annotations

import numpy as np


def braking_action(x_hat: np.ndarray, speed_scale: float = 0.2) -> np.ndarray:
    """Backup control: surge force and yaw moment opposing the estimated ``u`` and ``r``."""
    return np.clip(-np.nan_to_num(x_hat[:, [3, 5]]) / speed_scale, -1.0, 1.0)


#: Elastic amounts below this are numerical noise, not a relaxed row (reported as 0).
RELAXED_TOL = 1e-7

