"""marine_env: PettingZoo parallel environment of underactuated marine vehicles (Garg & Panagou).

``parallel_env(**kwargs)`` builds the ParallelEnv, ``env(**kwargs)`` its AEC form; both are also
registered with PettingZoo as ``marine_shield/MarineVehicles-v0``.
"""

from __future__ import annotations

import pettingzoo
from pettingzoo.utils import parallel_to_aec, wrappers

from marine_env.config import EnvConfig, RewardConfig
from marine_env.env import MarineVehiclesEnv
from marine_env.scenarios import Scenario
from marine_env.vessel import DEFAULT_VESSEL, PAPER_AS_PRINTED, VesselParams

ENV_ID = "marine_shield/MarineVehicles-v0"


def parallel_env(**kwargs) -> MarineVehiclesEnv:
    """The ParallelEnv; keyword arguments as :class:`EnvConfig`."""
    return MarineVehiclesEnv(**kwargs)


def raw_env(**kwargs):
    """AEC form of :func:`parallel_env` without wrappers."""
    return parallel_to_aec(parallel_env(**kwargs))


def env(**kwargs):
    """AEC form with PettingZoo's order-enforcing wrapper."""
    return wrappers.OrderEnforcingWrapper(raw_env(**kwargs))


if ENV_ID not in pettingzoo.parallel_registry:
    pettingzoo.register("parallel", ENV_ID, entry_point="marine_env:parallel_env")
    pettingzoo.register("aec", ENV_ID, entry_point="marine_env:env")

__all__ = ["ENV_ID", "DEFAULT_VESSEL", "EnvConfig", "MarineVehiclesEnv", "PAPER_AS_PRINTED",
           "RewardConfig", "Scenario", "VesselParams", "env", "parallel_env", "raw_env"]
