"""The least start distance that puts a pair of vessels at rest inside the shield's robust pair
sets (``h_hat <= 0`` and ``h_bar_hat <= 0`` at ``x_hat = x``), for ``EnvConfig.start_gap``.

The random scenario spaces its starts by ``marine_env.scenarios.start_gap``: the env's own
``h_ij`` (centres ``d_s`` apart) at rest under ``gamma``, without the estimation error. The
shield's pair row is stricter: on the bow points (``pair_lead``, kept ``d_s + 2 l`` apart), and
shifted by ``eps |dh/dX|`` at both levels (``shields.rows.rd2``). A start between the two gaps
begins outside the row's set, where the row asks for a recovery that a vessel at rest cannot make
and the elastic fallback relaxes it (measured in dense random crowds, N = 256 under an
adversarial current: about 170 pairs of each episode). :func:`robust_start_gap`
finds the distance by bisection over the worst of a grid of both headings, the bows facing each
other included (the corner where the bow points are closest), at ``x_hat = x``, and adds the
estimate's own error.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

import marine_env
from shields.config import ShieldConfig
from shields.filter import FilterModel, SafetyFilter


def pair_values(distance: float, headings: np.ndarray, core: SafetyFilter) -> np.ndarray:
    """``max(h_hat, h_bar_hat)`` of the pair row of two vessels at rest ``distance`` apart on
    the x axis, for each row of ``headings`` (H, 2)."""
    out = np.empty(len(headings))
    for k, (psi_a, psi_b) in enumerate(headings):
        x = np.zeros((2, 6))
        x[1, 0] = distance
        x[:, 2] = psi_a, psi_b
        step = core.rows(x)
        out[k] = max(step.h_hat[0], step.h_bar_hat[0])  # the pair row comes first
    return out


def robust_start_gap(gamma: float, eps: float, current: str = "adversarial",
                     config: ShieldConfig | None = None, n_headings: int = 12,
                     tol: float = 1e-3) -> float:
    """The least distance (m) at which two vessels at rest in any of ``n_headings`` x
    ``n_headings`` headings (plus the bows facing each other) start inside the robust pair
    sets of a shield with ``config`` (default: ``ShieldConfig()``) under ``gamma``, ``eps`` and
    the ``current`` model (a uniform one, ``constant`` or ``time_varying``, drifts both vessels
    alike and adds nothing to the pair rows; the others count each vessel's current apart),
    plus ``2 eps``: every estimate in the eps-ball (each vessel's position off by up to
    ``eps``) starts inside too."""
    env = marine_env.parallel_env(n_agents=2, scenario="head_on", gamma=gamma, eps=eps,
                                  current=current if gamma > 0 else "none",
                                  noise="uniform" if eps > 0 else "none")
    env.reset(seed=0)
    # the pair row's values do not depend on the mode; the centralized layout always holds it
    # (a decentralized one drops a pair its neighbour bound proves inactive, and row 0 would
    # then be another barrier)
    core = SafetyFilter(FilterModel.from_env(env),
                        replace(config or ShieldConfig(), mode="centralized"))
    grid = np.linspace(-np.pi, np.pi, n_headings, endpoint=False)
    headings = np.array([(a, b) for a in grid for b in grid] + [(0.0, np.pi)])
    low, high = 0.5, 40.0
    if pair_values(high, headings, core).max() > 0.0:
        raise ValueError(f"robust_start_gap: no gap up to {high} m at gamma={gamma}, eps={eps}")
    while high - low > tol:
        mid = 0.5 * (low + high)
        low, high = (mid, high) if pair_values(mid, headings, core).max() > 0.0 else (low, mid)
    return high + 2.0 * eps
