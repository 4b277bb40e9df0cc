"""RLlib smoke test: the docs' example (``docs/rl.md``, section "RLlib", its ```py block)
trains PPO with one shared policy on the shielded 2-agent env through RLlib's PettingZoo
wrapper for one ``train()`` iteration."""

from __future__ import annotations

import contextlib
import io
import math
import re
from pathlib import Path

import pytest

PAGE = Path(__file__).resolve().parent.parent / "docs" / "rl.md"


def _example() -> str:
    section = PAGE.read_text().split("## RLlib", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"^```py\n(.*?)^```", section, flags=re.S | re.M)
    if len(blocks) != 1:
        raise AssertionError(f"expected one ```py block in the docs' RLlib section, got "
                             f"{len(blocks)}")
    return blocks[0]


def test_readme_rllib_example_trains_one_iteration(tmp_path, monkeypatch):
    pytest.importorskip("ray.rllib", reason="the ray extra is not installed")
    pytest.importorskip("torch", reason="RLlib's PPO needs torch")
    import ray

    from shields import Shield

    monkeypatch.chdir(tmp_path)
    ray.init(num_cpus=2, include_dashboard=False, logging_level="warning")
    namespace, printed = {"__name__": "__readme__"}, io.StringIO()
    try:
        with contextlib.redirect_stdout(printed):
            exec(compile(_example(), "docs/rl.md RLlib example", "exec"), namespace)
    finally:
        ray.shutdown()
    config, result = namespace["config"], namespace["result"]
    assert "env steps" in printed.getvalue()
    assert result["training_iteration"] == 1
    runners = result["env_runners"]
    batch = config.train_batch_size_per_learner
    assert runners["num_env_steps_sampled_lifetime"] >= batch
    # the sampling env is the Shield; episodes last at most its max_time; returns are finite
    env = namespace["algo"].env_runner.env.envs[0].unwrapped.par_env
    assert isinstance(env, Shield) and env.last_report is not None  # the shield filtered
    assert runners["episode_len_max"] <= env.unwrapped.max_cycles
    assert math.isfinite(runners["episode_return_mean"])
    learner = result["learners"]["shared"]  # one policy for both agents
    assert set(result["learners"]) == {"shared", "__all_modules__"}
    assert learner["num_module_steps_trained"] >= batch  # both agents' steps
    for key in ("total_loss", "policy_loss", "vf_loss", "entropy", "mean_kl_loss"):
        assert math.isfinite(learner[key]), (key, learner[key])
    assert learner["entropy"] > 0
