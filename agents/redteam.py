"""Red-team proposals: each agent pushes as hard as it can into its most critical barrier."""

from __future__ import annotations

import numpy as np

from shields.rows.rd2 import barrier_terms


class RedTeamPolicy:
    """For each agent, the box corner that maximizes ``d h_bar / dt`` (the sign of ``L_g h_bar``)
    of its barrier with the largest ``h_bar`` at ``x_hat``: what the shield must stop. Needs the
    env (``predict(observations, env)``); sees only ``x_hat``, as a policy would."""

    def __init__(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)

    def predict(self, observations: dict, env=None) -> dict[str, np.ndarray]:
        if env is None:
            raise ValueError("RedTeamPolicy.predict needs env (the model and x_hat)")
        base = env.unwrapped
        lay, x_hat = base.layout, base.x_hat
        terms = barrier_terms(x_hat, base.scenario.safety, lay, base.vessel, base.gamma,
                              base.scenario.h_bar_gain, 1e-2)
        agents = list(base.agents)
        actions = {}
        for i, agent in enumerate(agents):
            own = lay.of_agent[i]
            k = own[np.argmax(terms.h_bar[own])]
            slot = 0 if lay.agent_a[k] == i else 2
            push = np.sign(terms.lg_h_bar[k, slot:slot + 2])
            push[push == 0] = self.rng.choice([-1.0, 1.0])  # no authority: pick a side
            actions[agent] = push.astype(np.float32)
        return {a: actions[a] for a in observations}
