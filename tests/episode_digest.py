"""A digest of whole shielded episodes: observations, applied actions, rewards and infos hashed
step by step, for checking that a change of the code leaves every episode bit for bit the same."""

from __future__ import annotations

import hashlib
import numbers

import numpy as np

import marine_env
from agents import NominalPolicy, RandomPolicy
from shields import Shield

#: The cases: (name, env options, shield options, policy). Each runs with several seeds.
CASES = {
    "centralized": (dict(scenario="random", n_agents=4, current="adversarial", gamma=0.3,
                         noise="uniform", eps=0.1), {}, "nominal"),
    "centralized_random": (dict(scenario="random", n_agents=4, current="adversarial",
                                gamma=0.5, noise="adversarial", eps=0.2), {}, "random"),
    "paper": (dict(scenario="paper", current="time_varying", gamma=0.3, noise="uniform",
                   eps=0.1), {}, "zero"),
    "filter_only": (dict(scenario="random", n_agents=4, current="time_varying", gamma=0.5,
                         noise="uniform", eps=0.2), dict(clf=False), "random"),
    "decentralized": (dict(scenario="random", n_agents=8, current="adversarial", gamma=0.3,
                           noise="uniform", eps=0.1), dict(mode="decentralized"), "nominal"),
}
#: Keys of ``info[agent]`` and ``info[agent]["shield"]`` outside the digest: the resolved options
#: of the first step's info (metadata, not behaviour; ``tests/test_resolved.py`` checks them) and
#: the safety status and the goal flag, functions of keys the digest holds
#: (``tests/test_safety_status.py`` checks them).
SKIPPED_KEYS: frozenset = frozenset({"shield_config", "safety", "goal_relaxed"})


def _feed(digest, value) -> None:
    if isinstance(value, dict):
        for key in sorted(value):
            if key in SKIPPED_KEYS:
                continue
            digest.update(str(key).encode())
            _feed(digest, value[key])
    elif isinstance(value, (list, tuple)):
        digest.update(b"[")
        for item in value:
            _feed(digest, item)
        digest.update(b"]")
    elif isinstance(value, np.ndarray):
        digest.update(str(value.dtype).encode() + str(value.shape).encode())
        digest.update(np.ascontiguousarray(value).tobytes())
    elif isinstance(value, (bool, np.bool_)) or value is None or isinstance(value, str):
        digest.update(repr(value).encode())
    elif isinstance(value, numbers.Number):
        digest.update(np.float64(value).tobytes())
    else:
        digest.update(repr(value).encode())


def episode_digest(case: str, seed: int, steps: int = 80) -> str:
    """The sha256 of ``steps`` steps of ``case`` (:data:`CASES`) reset with ``seed``."""
    env_options, shield_options, policy_name = CASES[case]
    env = Shield(marine_env.parallel_env(**env_options), **shield_options)
    observations, infos = env.reset(seed=seed)
    policy = {"nominal": NominalPolicy(), "random": RandomPolicy(seed=seed)}.get(policy_name)
    digest = hashlib.sha256()
    _feed(digest, observations)
    _feed(digest, infos)
    for _ in range(steps):
        if not env.agents:
            break
        if policy is None:
            actions = {a: np.zeros(2, dtype=np.float32) for a in env.agents}
        else:
            actions = policy.predict(observations, env)
        observations, rewards, terminations, truncations, infos = env.step(actions)
        for value in (observations, rewards, terminations, truncations, infos):
            _feed(digest, value)
    _feed(digest, env.unwrapped.state())
    return digest.hexdigest()
