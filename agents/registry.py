"""Proposal policies by name, for the scripts and the sweep: ``policy_factory(name)(seed)``."""

from __future__ import annotations

from collections.abc import Callable
from functools import cache

from agents import POLICIES, load_policy
from agents.redteam import RedTeamPolicy
from agents.rl.sb3 import ATTACKER, PRETRAINED

POLICY_CLASSES = {**POLICIES, "redteam": RedTeamPolicy}
SEEDED_POLICIES = ("random", "redteam")  # built with the episode's seed
#: ppo and attacker: the shipped models of agents/pretrained (the rl extra)
POLICY_NAMES = (*sorted(POLICY_CLASSES), "ppo", "attacker")


@cache
def trained_policy(path: str | None = None):
    """A saved SB3 policy (default: the shipped one, ``agents/pretrained``), loaded once per
    path: it resets its decision hold per episode, so one object serves every episode."""
    return load_policy(PRETRAINED if path is None else path)


def policy_factory(name: str, model: str | None = None) -> Callable[[int], object]:
    """``seed -> policy`` for one of :data:`POLICY_NAMES` (``model``: the saved model ``ppo``
    loads, default the shipped one)."""
    if model is not None and name != "ppo":
        raise ValueError(f"model={model!r} is only for the policy 'ppo', not {name!r}")
    if name == "ppo":
        return lambda seed: trained_policy(None if model is None else str(model))
    if name == "attacker":
        return lambda seed: trained_policy(str(ATTACKER))
    if name not in POLICY_CLASSES:
        raise ValueError(f"policy {name!r}: expected one of {POLICY_NAMES}")
    cls = POLICY_CLASSES[name]
    return (lambda seed: cls(seed)) if name in SEEDED_POLICIES else (lambda seed: cls())
