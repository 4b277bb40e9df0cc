"""The RL route: the rl extra's import (``extra``), SB3 policies and their loading (``sb3``), the
vectorized env over agents (``vec_env``), training (``training``, ``callbacks``, ``shaping``,
``lagrangian``, ``parallel``, ``redteam_reward``), velocity set-points (``setpoint``) and
evaluation (``evaluation``)."""
