"""How the filter core turns one step's rows into QPs and back (``ShieldConfig.mode``).

Each strategy is built by :func:`make_strategy` from the filter's model and its
:class:`shields.resolved.ResolvedShield`, whose flat options it reads.

A strategy answers four questions for :class:`shields.filter.SafetyFilter`:

- ``layout(x_hat)``: the barriers of this step (``marine_env.safety.BarrierLayout``);
- ``structures(layout)``: the QP structures (plain, elastic) the rows are assembled into;
- ``qp_rows(rows, layout, proposal)``: the rows as the QP holds them;
- ``unpack(z, structure, layout)``: actions, CLF slacks, per-barrier gains and elastic amounts
  in the step's barrier order;
- ``block_diagonal``: whether the QP splits into independent per-agent blocks (then
  ``solver="auto"`` takes the compiled block solver, ``shields.solve.batch_qp``);
- ``retry_rows(rows, z, structure, layout)``: rows for one more elastic solve after the elastic
  fallback (decentralized: a partner takes over a relaxed share), or None;
- ``resolve(rows, layout, proposal, answer, weights)``: after the elastic fallback, a better
  unpacked ``answer = (actions, d1, dk, elastic)`` as a
  ``shields.strategies.cluster.ClusterOutcome``, or
  None when there is nothing to do (decentralized: the neighbourhoods of the agents with a
  relaxed row re-solved as joint QPs, ``shields.strategies.cluster``).

``centralized`` (:class:`Centralized`) solves one joint QP over every barrier of the env's
layout; ``decentralized`` (``shields.strategies.decentralized``) one small QP per agent, on the
pairs that
can matter within the step.
"""

from __future__ import annotations

import numpy as np

from marine_env.safety import BarrierLayout
from shields.config import MODES
from shields.resolved import ResolvedShield
from shields.solve.qp import QPStructure, Rows, unpack
from shields.strategies.decentralized import Decentralized


class Centralized:
    """The joint QP over all agents and all barriers of ``model.layout``."""

    name = "centralized"
    block_diagonal = False  # rows couple agents (shields.solve.solver.resolve_solver)

    def __init__(self, model, resolved: ResolvedShield) -> None:
        self.model = model
        self._structures = tuple(
            QPStructure(model.layout, resolved.clf, resolved.slack_gain, elastic=elastic,
                        clf_cuts=resolved.clf_cuts) for elastic in (False, True))

    def layout(self, x_hat: np.ndarray) -> BarrierLayout:
        return self.model.layout

    def structures(self, layout: BarrierLayout) -> tuple[QPStructure, QPStructure]:
        return self._structures

    def qp_rows(self, rows: Rows, layout: BarrierLayout, proposal=None) -> Rows:
        return rows

    @staticmethod
    def unpack(z: np.ndarray, structure: QPStructure, layout: BarrierLayout):
        return unpack(z, structure)

    def retry_rows(self, rows: Rows, z: np.ndarray, structure: QPStructure,
                   layout: BarrierLayout) -> Rows | None:
        """Rows for one more elastic solve after the elastic one, or None (the joint QP's
        elastic answer is final)."""
        return None

    def accept_retry(self, ok: bool) -> None:
        """Told whether the retry's answer replaced the elastic one."""

    def resolve(self, rows: Rows, layout: BarrierLayout, proposal: np.ndarray, answer: tuple,
                weights) -> None:
        """Nothing to do: the joint QP's elastic answer is already the joint one."""
        return None


def make_strategy(model, resolved: ResolvedShield):
    """The strategy of ``resolved.mode`` for the filter's ``model`` (``shields.filter
    .FilterModel``)."""
    if not isinstance(resolved, ResolvedShield):
        raise TypeError(f"make_strategy(resolved={resolved!r}): expected a ResolvedShield")
    if resolved.mode == "centralized":
        return Centralized(model, resolved)
    if resolved.mode == "decentralized":
        return Decentralized(model, resolved)
    raise ValueError(f"ShieldConfig.mode={resolved.mode!r}: expected one of {MODES}")
