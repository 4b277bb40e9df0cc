"""Estimated joint states near a barrier's boundary, and the proposals tried there.

The certificate (``shields.certificate``) needs ``s = h_bar(x_hat) + l_h_bar eps <= 0`` and the
eps-ball inside ``{h <= 0}``; a step can only come close to breaking it where either is close to
0. :class:`BoundarySampler` draws a state in the declared domain (speeds within
``shields.rows.lipschitz.SafetyDomain``) and moves the barrier's agents along the gradient
(Newton steps of least norm) until the chosen quantity sits at a random level in
``[-band, 0]``:

- ``h_bar``: the row's first level as the QP takes it, ``h_bar_hat`` (``s`` in ``margin="full"``);
- ``h``: the barrier's upper bound over the eps-ball, ``h_hat``, by the pose, then
  ``h_bar_hat`` by the speeds (which leave ``h`` as it is) to a level a certificate can hold
  (:meth:`BoundarySampler._speed_target`);
- ``both``: ``h_hat`` by the pose, then ``h_bar_hat`` into the band by the speeds;
- ``toward``: ``h_hat`` by the pose, then the speeds toward the boundary (``h_bar_hat > 0``):
  never certifiable, these states are the search's control, where true departures exist.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from marine_env.safety import PAIR, barrier_geometry
from marine_env.vessel import PSI
from shields.filter import SafetyFilter
from shields.rows.lipschitz import reach_level

PLACEMENTS = ("h_bar", "h", "both", "toward")
#: ``toward``: the level of ``h_bar_hat`` the speeds aim at, in bands (the domain stops them).
TOWARD_BANDS = 20.0
PROPOSALS = ("random", "push", "push_all")
#: Probability that a sampled speed component sits at the corner of the agent's speed box.
CORNER_FRACTION = 1.0 / 3.0
#: The largest reach level the sampler leaves (the certificate needs <= 1).
MAX_LEVEL = 0.97
POSE, SPEEDS = (0, 1, 2), (3, 4, 5)


@dataclass(frozen=True)
class Placed:
    """One state near a barrier's boundary: ``x_hat`` (N, 6), the barrier (index in the
    model's layout, kind), how it was placed and its two levels there."""

    x_hat: np.ndarray
    barrier: int
    kind: int
    placement: str
    h_bar_hat: float
    h_hat: float


class BoundarySampler:
    """States of one filter's scenario near a barrier's boundary (module docstring).
    ``speed_fraction``: the largest speed as a fraction of the domain's bounds; the Newton
    steps keep the step's reach level below :data:`MAX_LEVEL`."""

    def __init__(self, filt: SafetyFilter, band: float, rng: np.random.Generator,
                 speed_fraction: float = 0.8, iterations: int = 20) -> None:
        if band <= 0:
            raise ValueError(f"BoundarySampler(band={band!r}): expected a band > 0")
        self.filt, self.band, self.rng = filt, band, rng
        self.speed_fraction, self.iterations = speed_fraction, iterations
        self.layout = filt.model.layout
        self.bounds = filt.domain.speed_bounds

    def start(self) -> np.ndarray:
        """A joint state: the scenario's start positions jittered, headings within the view
        cone, each agent's speeds within a random fraction of the domain's bounds (a third of
        the components at that fraction's corners)."""
        rng, scenario = self.rng, self.filt.model.scenario
        n = scenario.n_agents
        x = np.zeros((n, 6))
        x[:, :2] = scenario.initial_states[:, :2] + rng.normal(0.0, 1.5, size=(n, 2))
        bearing = np.arctan2(*(scenario.poi - x[:, :2])[:, ::-1].T)
        x[:, PSI] = bearing + rng.uniform(-0.9, 0.9, size=n) * scenario.fov_half_angle
        scale = rng.uniform(0.0, self.speed_fraction, size=(n, 1))
        speeds = rng.uniform(-1.0, 1.0, size=(n, 3))
        corner = rng.uniform(size=(n, 3)) < CORNER_FRACTION
        speeds[corner] = np.sign(speeds[corner])
        x[:, 3:] = speeds * scale * self.bounds
        return x

    def place(self, kind: int) -> Placed | None:
        """A state with a barrier of ``kind`` near its boundary, or None where the Newton steps
        did not reach the band."""
        candidates = np.flatnonzero(self.layout.kind == kind)
        m = int(self.rng.choice(candidates))
        placement = PLACEMENTS[self.rng.integers(len(PLACEMENTS))]
        x = self.start()
        target = -self.rng.uniform(0.0, self.band)
        if placement == "h_bar":
            x = self._settle(x, m, "h_bar", POSE + SPEEDS, target)
        else:
            x = self._settle(x, m, "h", POSE, target)
            if x is not None:
                x = self._settle(x, m, "h_bar", SPEEDS, self._speed_target(x, m, placement))
        if x is None:
            return None
        rows = self.filt.rows(x, self.layout)
        h_bar_hat, h_hat = float(rows.h_bar_hat[m]), float(rows.h_hat[m])
        inside = [h_bar_hat] if placement == "h_bar" else [h_hat] + (
            [h_bar_hat] if placement == "both" else [])
        toward = placement == "toward"
        if not all(-self.band <= q <= 0.0 for q in inside) or (h_bar_hat > 0.0) != toward:
            return None
        return Placed(x, m, kind, placement, h_bar_hat, h_hat)

    def _speed_target(self, x: np.ndarray, m: int, placement: str) -> float:
        """The level of ``h_bar_hat`` the speeds are moved to: within the band (``both``),
        above 0 (``toward``), or (``h``) anywhere down to ``-4 dt`` times the certified
        margin, where the row at the largest gain ``1 / dt`` can still be met
        (``shields.certificate``: ``row <= -delta s``)."""
        if placement == "both":
            return -self.rng.uniform(0.0, self.band)
        if placement == "toward":
            return TOWARD_BANDS * self.band
        margin = float(self.filt.rows(x, self.layout).certified_margin[m])
        depth = 4.0 * self.filt.model.dt * margin if np.isfinite(margin) else self.band
        return -self.rng.uniform(0.0, max(depth, self.band))

    def _settle(self, x: np.ndarray, m: int, quantity: str, components: tuple,
                target: float) -> np.ndarray | None:
        """Newton steps of least norm on ``components`` of the barrier's agents until
        ``quantity`` (``h_bar``: ``h_bar_hat``; ``h``: ``h_hat``) is within 2% of the band
        of ``target``; speeds kept within the sampler's bounds."""
        lay = self.layout
        agents = [lay.agent_a[m]] + ([lay.agent_b[m]] if lay.kind[m] == PAIR else [])
        mask = np.zeros(12)
        for slot in range(len(agents)):
            mask[6 * slot + np.array(components)] = 1.0
        top = self.speed_fraction * self.bounds
        x = x.copy()
        for _ in range(self.iterations):
            rows = self.filt.rows(x, lay)
            if quantity == "h_bar":
                value, grad = rows.h_bar_hat[m], rows.grad_h_bar[m].copy()
            else:
                value, grad = rows.h_hat[m], pose_gradient(x, self.filt, m)
            if not np.isfinite(value):
                return None
            if abs(value - target) <= 0.02 * self.band:
                return x
            grad *= mask
            norm2 = float(grad @ grad)
            if norm2 < 1e-12:
                return None
            move = -(value - target) * grad / norm2
            move *= min(1.0, 2.0 / max(np.linalg.norm(move), 1e-12))  # at most 2 per step
            for slot, i in enumerate(agents):
                x[i] += move[6 * slot:6 * slot + 6]
                x[i, 3:] = np.clip(x[i, 3:], -top, top)
            self._into_domain(x, agents)
        return x

    def _into_domain(self, x: np.ndarray, agents: list) -> None:
        """In place: the speeds of ``agents`` scaled down until the step's reach level is at
        most :data:`MAX_LEVEL` (``shields.rows.lipschitz.reach_level``; above 1 nothing is
        certified)."""
        model = self.filt.model
        for _ in range(30):
            level = reach_level(x[agents], model.eps, model.dt, model.vessel, self.filt.domain)
            if level.max() <= MAX_LEVEL:
                return
            x[np.array(agents)[level > MAX_LEVEL], 3:] *= 0.9


def pose_gradient(x: np.ndarray, filt: SafetyFilter, m: int) -> np.ndarray:
    """``dh/dX`` (12,) of barrier ``m`` (the shield's ``h``) over its agents' states, the pose
    components filled (``h`` does not depend on the speeds)."""
    _, grad, _ = barrier_geometry(x, filt.spec, filt.model.layout)
    out = np.zeros(12)
    out[0:3], out[6:9] = grad[m, 0:3], grad[m, 3:6]
    return out


def proposals(filt: SafetyFilter, placed: Placed, rng: np.random.Generator) -> dict:
    """Normalized joint proposals (N, 2) by name (:data:`PROPOSALS`): uniform in the box;
    ``push``: the placed barrier's agents at the box corner that raises its ``h_bar`` fastest
    (the sign of ``L_g h_bar``), the others uniform; ``push_all``: every agent at that corner
    for its own barrier of largest ``h_bar_hat`` (``agents.redteam.RedTeamPolicy`` on the
    estimate)."""
    lay, n = filt.model.layout, filt.model.scenario.n_agents
    rows = filt.rows(placed.x_hat, lay)
    random = rng.uniform(-1.0, 1.0, size=(n, 2))
    push = random.copy()
    _corner(push, rows.lg_h_bar[placed.barrier], lay, placed.barrier, rng, both=True)
    push_all = random.copy()
    for i in range(n):
        own = lay.of_agent[i]
        m = own[np.argmax(rows.h_bar_hat[own])]
        _corner(push_all, rows.lg_h_bar[m], lay, m, rng, agent=i)
    return {"random": random, "push": push, "push_all": push_all}


def _corner(action: np.ndarray, lg: np.ndarray, lay, m: int, rng: np.random.Generator,
            both: bool = False, agent: int | None = None) -> None:
    """In place: the agents of barrier ``m`` (``both``) or ``agent`` at the sign of their
    ``L_g h_bar`` slot (a random sign where it is 0)."""
    slots = [(lay.agent_a[m], 0)] + ([(lay.agent_b[m], 2)] if lay.kind[m] == PAIR else [])
    for i, slot in slots:
        if both or i == agent:
            corner = np.sign(lg[slot:slot + 2])
            corner[corner == 0] = rng.choice([-1.0, 1.0], size=int((corner == 0).sum()))
            action[i] = corner
