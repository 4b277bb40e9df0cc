"""agents: anything that proposes a joint action (``predict(observations, env) -> actions``)."""

from agents.approach import ApproachPlanner, PlannerConfig
from agents.base import Policy
from agents.rl.sb3 import load_policy
from agents.simple import NominalPolicy, RandomPolicy, ZeroPolicy
from marine_env import __version__

POLICIES = {"zero": ZeroPolicy, "nominal": NominalPolicy, "random": RandomPolicy,
            "approach": ApproachPlanner}

__all__ = ["POLICIES", "ApproachPlanner", "NominalPolicy", "PlannerConfig", "Policy",
           "RandomPolicy", "ZeroPolicy", "__version__", "load_policy"]
