"""``shields.fast_path`` against the staged pipeline (``shields.filter`` with the fast path
turned off), bit for bit: every report field, the applied action and the info, on random
states that take every branch (solved and certified, a failed first solve handed back to the
elastic fallback, a QP with NaN)."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
from test_fast_path import perturbed, same_info

import marine_env
import shields.filter as filter_module
from agents.rl.training import RL_SHIELD
from shields import Shield, StepReport, fast_path

FIELDS = ("proposed", "applied", "delta_clf", "delta_cbf", "h_hat", "h_bar_hat", "v", "v_hat",
          "elastic", "certified_barrier", "reversal")


def run(steps: int, seed: int, options: dict):
    """Reports, applied actions and info of ``Shield.filter`` on perturbed states."""
    env = Shield(marine_env.parallel_env(eps=0.1, noise="uniform", gamma=0.3,
                                         current="constant"), **options)
    env.reset(seed=0)
    rng, base = np.random.default_rng(seed), env.unwrapped.x_hat
    agents, layout = list(env.unwrapped.agents), env.unwrapped.layout
    out, previous = [], None
    for step in range(steps):
        x = perturbed(rng, base) if step % 3 else base + rng.normal(0, 0.02, base.shape)
        if step == 7:
            x[1, 3] = np.nan  # a QP with NaN: the staged path reports it
        applied, report = env.core.filter(x, rng.uniform(-1, 1, (4, 2)), previous)
        previous = applied
        out.append((applied, report, report.agent_infos(agents, layout)))
    return out


@pytest.mark.parametrize("options", [{}, {"view_barrier": "braking", "fallback": "relaxed"},
                                     RL_SHIELD])  # the RL route's pure safety filter: no CLF
def test_fast_first_solve_equals_the_staged_pipeline(monkeypatch, options):
    paths = Counter()
    first_solve = fast_path.first_solve

    def counted(*args):
        result = first_solve(*args)
        paths["none" if result is None else result[0]] += 1
        return result

    monkeypatch.setattr(filter_module, "first_solve", counted)
    fast = run(120, 5, options)
    monkeypatch.setattr(filter_module, "first_solve", lambda *args: None)
    staged = run(120, 5, options)
    assert paths["done"] > 0 and paths["staged"] > 0 and paths["none"] >= 2, paths
    for (applied, report, info), (want, expected, expected_info) in zip(fast, staged):
        np.testing.assert_array_equal(applied, want)
        assert (report.status, report.message, report.fallback) == (
            expected.status, expected.message, expected.fallback)
        for name in FIELDS:
            np.testing.assert_array_equal(getattr(report, name), getattr(expected, name),
                                          err_msg=name)
        assert set(report.timings) == set(expected.timings)
        same_info(info, expected_info)


def test_step_report_of_equals_the_initializer():
    values = (np.zeros((2, 2)), np.ones((2, 2)), np.zeros(2), np.zeros(3), np.zeros(3),
              np.zeros(3), np.zeros(2), np.zeros(2), "solved", "", "none", np.zeros(5), 2,
              np.ones(3, dtype=bool), None, {"filter": 1e-4})
    fast, reference = StepReport.of(*values), StepReport(*values)
    assert list(fast.__dict__) == list(reference.__dict__)
    assert all(fast.__dict__[k] is reference.__dict__[k] for k in reference.__dict__)
    with pytest.raises(TypeError, match="expected 16"):
        StepReport.of(*values[:-1])
