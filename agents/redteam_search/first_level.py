"""The certificate's chain along the held step: the true first level ``h_bar`` against its bound.

``shields.certificate`` proves ``h <= 0`` over the step through ``h_bar``: with the row met
under the certified margins, the true ``h_bar`` stays ``<= s (1 - delta t) <= 0``. The sampled
constants (``shields.rows.lipschitz``: ``l_h_bar``, ``l_row``, ``M``) enter that claim directly,
while ``h`` keeps the slack of ``h_dot <= -k h``: a constant too small shows here first. An
excess ``h_bar(x(t)) - s (1 - delta t) > 0`` breaks the chain, even where ``h`` stays inside.
:class:`FirstLevel` is that excess as an objective of ``worst_case.WorstCase``, so the same
search of the eps-ball maximizes it.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from agents.redteam_search.held_step import shifted_path
from agents.redteam_search.worst_case import Evaluation, Targets
from marine_env.physics import pack_vessel
from marine_env.safety import PAIR, BarrierLayout
from shields.rows.rd2 import barrier_terms


class FirstLevel:
    """The largest first-level excess over the held step of each target of one filter's
    scenario, each under the constant current ``current[t]`` (T, 4; e.g. the worst for its
    ``h``), with the step's ``s`` and ``delta`` (T,) (``shields.rows.stage.StepRows.s``,
    ``StepReport.delta_cbf``)."""

    def __init__(self, filt, s: np.ndarray, delta: np.ndarray, current: np.ndarray,
                 substeps: int) -> None:
        self.filt, self.s, self.delta, self.current = filt, s, delta, current
        self.substeps, self.vessel = substeps, pack_vessel(filt.model.vessel)

    def __call__(self, targets: Targets, owner: np.ndarray, noise: np.ndarray) -> Evaluation:
        model, r = self.filt.model, self.filt.resolved
        path = shifted_path(targets.x_a[owner] + noise[:, :6], targets.x_b[owner] + noise[:, 6:],
                            targets.tau_a[owner], targets.tau_b[owner], self.current[owner],
                            self.vessel, model.dt, self.substeps)
        excess, step = first_level_excess(
            targets.kind[owner], path, targets.poi[owner], self.s[owner], self.delta[owner],
            self.filt.spec, model.vessel, model.gamma, r.h_bar_gain, r.sigma, model.dt)
        return Evaluation(excess, excess, self.current[owner], step,
                          np.ones(len(owner), dtype=np.int64))


def first_level_excess(kind: np.ndarray, path: np.ndarray, poi: np.ndarray, s: np.ndarray,
                       delta: np.ndarray, spec, vessel, gamma: float, gain: float,
                       sigma: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(T,) the largest ``h_bar(x(t)) - s (1 - delta t)`` over the sub-steps of each barrier's
    true ``path`` (``held_step.shifted_path``), and the sub-step where it is reached;
    ``h_bar`` the shield's first level (``shields.rows.rd2.barrier_terms`` with its ``spec``,
    ``gamma``, ``gain``, ``sigma``) and ``s``, ``delta`` those of the step's certificate."""
    n_t = len(kind)
    pairs = np.flatnonzero(kind == PAIR)
    layout = BarrierLayout(2 * n_t, pair_list=tuple((2 * t, 2 * t + 1) for t in pairs))
    stacked = replace(spec, poi=np.repeat(poi, 2, axis=0), goals=np.zeros((2 * n_t, 2)))
    index = layout.n_pairs + (kind - 1) * 2 * n_t + 2 * np.arange(n_t)  # a view's own
    index[pairs] = np.arange(len(pairs))
    excess, step = np.full(n_t, -np.inf), np.zeros(n_t, dtype=np.int64)
    substeps = path.shape[0] - 1
    for j in range(substeps + 1):
        h_bar = barrier_terms(path[j], stacked, layout, vessel, gamma, gain, sigma).h_bar
        value = h_bar[index] - s * (1.0 - delta * j * dt / substeps)
        step[value > excess] = j
        excess = np.maximum(excess, value)
    return excess, step
