"""agents: anything that proposes a joint action (``predict(observations, env) -> actions``)."""

from agents.approach import ApproachPlanner, PlannerConfig
from agents.base import Policy
from agents.simple import NominalPolicy, RandomPolicy, ZeroPolicy

POLICIES = {"zero": ZeroPolicy, "nominal": NominalPolicy, "random": RandomPolicy,
            "approach": ApproachPlanner}



def load_policy(path, **kwargs):
    """A trained policy saved by :mod:`agents.rl.training` (``agents.rl.sb3.load_policy``; needs the
    ``rl`` extra), e.g. the shipped ``agents/pretrained/ppo_shielded.zip``."""
    from agents.rl.sb3 import load_policy as load

    return load(path, **kwargs)


__all__ = ["POLICIES", "ApproachPlanner", "NominalPolicy", "PlannerConfig", "Policy",
           "RandomPolicy", "ZeroPolicy", "load_policy"]
