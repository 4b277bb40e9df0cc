"""marine_env: PettingZoo parallel environment of underactuated marine vehicles (Garg & Panagou).

``parallel_env(**kwargs)`` builds the ParallelEnv, ``env(**kwargs)`` its AEC form; both are also
registered with PettingZoo as ``marine_shield/MarineVehicles-v0``. ``vector_env(num_envs,
seed, **kwargs)`` steps ``num_envs`` scenarios of one config together (Gymnasium's vector API).
"""

from __future__ import annotations

import pettingzoo
from pettingzoo.utils import wrappers
from pettingzoo.utils.conversions import parallel_to_aec_wrapper

from marine_env.config import EnvConfig, RewardConfig
from marine_env.env import MarineVehiclesEnv
from marine_env.first_run import compile_notice
from marine_env.scenarios import Scenario
from marine_env.validation import NonFiniteStateError
from marine_env.vector import MarineVectorEnv, VectorStep, vector_env
from marine_env.vessel import DEFAULT_VESSEL, PAPER_AS_PRINTED, VesselParams

__version__ = "0.2.0"

ENV_ID = "marine_shield/MarineVehicles-v0"


def parallel_env(**kwargs) -> MarineVehiclesEnv:
    """The ParallelEnv; keyword arguments as :class:`EnvConfig`."""
    return MarineVehiclesEnv(**kwargs)


class MarineAECEnv(parallel_to_aec_wrapper):
    """PettingZoo's AEC view of the parallel env, checking each agent's action at that agent's
    own turn, before it is buffered: a rejected action (``ValueError``/``TypeError`` naming the
    agent, as :meth:`MarineVehiclesEnv.validate_action`) changes nothing, and the turn can be
    retried with a good action."""

    def step(self, action) -> None:
        agent = self.agent_selection
        if self.terminations[agent] or self.truncations[agent]:
            if action is not None:
                raise ValueError(f"{agent} is done (terminated or truncated): its action must "
                                 f"be None, got {action!r}")
        else:
            action = self.env.validate_action(agent, action)
        super().step(action)


def raw_env(**kwargs) -> MarineAECEnv:
    """AEC form of :func:`parallel_env` without wrappers."""
    return MarineAECEnv(parallel_env(**kwargs))


def env(**kwargs):
    """AEC form with PettingZoo's order-enforcing wrapper."""
    return wrappers.OrderEnforcingWrapper(raw_env(**kwargs))


if ENV_ID not in pettingzoo.parallel_registry:
    pettingzoo.register("parallel", ENV_ID, entry_point="marine_env:parallel_env")
    pettingzoo.register("aec", ENV_ID, entry_point="marine_env:env")

__all__ = ["__version__", "ENV_ID", "DEFAULT_VESSEL", "EnvConfig", "MarineAECEnv",
           "MarineVectorEnv", "MarineVehiclesEnv", "NonFiniteStateError", "PAPER_AS_PRINTED",
           "RewardConfig", "Scenario", "VectorStep", "VesselParams", "compile_notice", "env",
           "parallel_env", "raw_env", "vector_env"]
