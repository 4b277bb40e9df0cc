"""agents: anything that proposes a joint action (``predict(observations, env) -> actions``)."""

from agents.base import Policy
from agents.simple import NominalPolicy, RandomPolicy, ZeroPolicy

POLICIES = {"zero": ZeroPolicy, "nominal": NominalPolicy, "random": RandomPolicy}

__all__ = ["POLICIES", "NominalPolicy", "Policy", "RandomPolicy", "ZeroPolicy"]
