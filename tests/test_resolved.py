"""``shields.resolved.resolve``: the automatic (``None``) options of a ``ShieldConfig`` decided
for an env's declared ``eps`` and mode, the rest passed through as given."""

from __future__ import annotations

import json

import pytest

import marine_env
from shields import Shield
from shields.config import ShieldConfig
from shields.resolved import ResolvedShield, resolve

ENV = {"dt": 0.05, "t_bar": 20.0, "h_bar_gain": 2.0, "uniform_current": True}


def _at(config: ShieldConfig, eps: float) -> ResolvedShield:
    return resolve(config, eps=eps, **ENV)


@pytest.mark.parametrize("eps, lead, row, reverse, munk", [
    (0.1, 0.5, "sampled", 1.0, 1.0), (0.25, 0.5, "sampled", 1.0, 1.0),
    (0.375, 0.25, "paper", 2.0, 0.5), (0.5, 0.0, "paper", 0.0, 0.0)])
def test_the_default_config_resolves_to_the_documented_automatic_values(eps, lead, row, reverse,
                                                                       munk):
    r = _at(ShieldConfig(), eps)
    assert (r.pair_lead, r.clf_row, r.reverse_speed) == (lead, row, reverse)
    assert r.clf_cuts == (ShieldConfig().goal.grid + 1 if row == "sampled" else 0)
    assert r.h_bar_gain == ENV["h_bar_gain"] and r.uniform_current is True
    assert r.view_munk == 0.0  # off by default; automatic where asked for (view.munk=None)
    assert _at(ShieldConfig(view={"munk": None}), eps).view_munk == munk
    assert _at(ShieldConfig(mode="decentralized"), eps).clf_row == "paper"
    assert (r.eps, r.dt, r.t_bar) == (eps, ENV["dt"], ENV["t_bar"])


def test_automatic_lists_exactly_the_options_that_were_none():
    assert set(_at(ShieldConfig(), 0.1).automatic) == {
        "clf_row", "h_bar_gain", "pair_lead", "uniform_current", "reverse_speed", "margin"}
    given = ShieldConfig.from_options({
        "goal.row": "paper", "h_bar_gain": 1.0, "barrier.pair_lead": 0.2,
        "barrier.uniform_current": False, "barrier.reverse_speed": 0.5, "view.munk": None,
        "goal.horizon": None, "margin": "local"})
    assert set(_at(given, 0.1).automatic) == {"view_munk", "clf_horizon"}
    assert _at(given, 0.1).clf_horizon == ENV["dt"]


def test_as_dict_round_trips_through_json():
    r = _at(ShieldConfig(mode="decentralized", view={"munk": None}), 0.2)
    data = json.loads(json.dumps(r.as_dict()))
    assert ResolvedShield.from_dict(data) == r


@pytest.mark.parametrize("eps", [0.0, 0.1, 0.25, 0.5, 1.0])
def test_an_explicit_option_is_never_overridden(eps):
    config = ShieldConfig.from_options({
        "goal.row": "sampled", "mode": "decentralized", "barrier.pair_lead": 0.3,
        "barrier.reverse_speed": 0.7, "view.munk": True, "barrier.uniform_current": False,
        "h_bar_gain": 3.0, "goal.horizon": 1.5, "margin": "local"})
    r = _at(config, eps)
    assert (r.margin, r.margin_share) == ("local", 1.0)
    assert (r.clf_row, r.pair_lead, r.reverse_speed, r.view_munk, r.uniform_current,
            r.h_bar_gain, r.clf_horizon) == ("sampled", 0.3, 0.7, 1.0, False, 3.0, 1.5)
    assert r.automatic == ()
    opposite = ShieldConfig.from_options({"goal.row": "paper", "barrier.pair_lead": 0.0,
                                          "barrier.reverse_speed": 0.0, "view.munk": False})
    r = _at(opposite, eps)
    assert (r.clf_row, r.pair_lead, r.reverse_speed, r.view_munk) == ("paper", 0.0, 0.0, 0.0)


def test_the_robust_defaults_move_continuously_with_eps():
    """The automatic bow lead, Munk share and reverse-speed limit keep their small-eps values
    up to eps 0.25 and reach their large-eps ones at 0.5 without a jump: on a fine grid, the
    lead and the Munk share never rise with eps and change by at most their slope times the
    step; the reverse limit only widens (to off at 0.5)."""
    grid = [k / 1000 for k in range(0, 601)]
    config = ShieldConfig(view={"munk": None})
    lead = [_at(config, e).pair_lead for e in grid]
    munk = [_at(config, e).view_munk for e in grid]
    reverse = [_at(config, e).reverse_speed for e in grid]
    for values, top in ((lead, 0.5), (munk, 1.0)):
        steps = [b - a for a, b in zip(values, values[1:])]
        assert max(steps) <= 0.0 and min(steps) >= -top / 0.25 * 0.001 - 1e-12
        assert values[250] == top and values[500] == 0.0
    active = [r for r in reverse if r > 0.0]
    assert all(b >= a for a, b in zip(active, active[1:])) and active[0] == 1.0
    assert reverse[499] > 100.0 and reverse[500] == 0.0  # the limit widens to none
    share = [_at(config, e).margin_share for e in grid]  # the QP's share of the local margins
    steps = [b - a for a, b in zip(share, share[1:])]
    assert max(steps) <= 0.0 and min(steps) >= -1.0 / 0.25 * 0.001 - 1e-12
    assert share[250] == 1.0 and share[500] == 0.0


def test_the_shield_reports_the_options_it_resolved_on_the_first_step_of_each_episode():
    import marine_env
    from shields import Shield

    env = Shield(marine_env.parallel_env(noise="uniform", eps=0.1, max_cycles=4),
                 mode="decentralized")
    for seed in (0, 1):
        env.reset(seed=seed)
        zero = {a: [0.0, 0.0] for a in env.agents}
        _, _, _, _, first = env.step(zero)
        expected = resolve(env.config, eps=0.1, dt=env.unwrapped.dt,
                           t_bar=env.unwrapped.scenario.t_bar,
                           h_bar_gain=env.unwrapped.scenario.h_bar_gain,
                           uniform_current=env.core.model.uniform_current)
        for agent in env.agents:
            assert first[agent]["shield_config"] == expected.as_dict()
            assert first[agent]["shield_config"]["clf_row"] == "paper"  # decentralized
        json.dumps(first[env.agents[0]]["shield_config"])  # JSON-ready
        _, _, _, _, later = env.step(zero)
        assert all("shield_config" not in later[a] for a in env.agents)
        assert env.last_report.resolved == expected


def test_a_uniform_current_claim_on_a_non_uniform_current_model_is_refused():
    """``uniform_current=True`` drops the relative current's worst case from the pair rows;
    under the adversarial current (each vessel its own worst case) that premise is false."""
    claim = {"barrier": {"uniform_current": True}}
    env = marine_env.parallel_env(n_agents=2, scenario="random", current="adversarial", gamma=0.5)
    with pytest.raises(ValueError, match=r"uniform_current=True.*'adversarial' is not uniform"):
        Shield(env, **claim)
    uniform = marine_env.parallel_env(n_agents=2, scenario="random", current="constant",
                                      gamma=0.5)
    assert Shield(uniform, **claim).core.resolved.uniform_current is True
    assert Shield(env).core.resolved.uniform_current is False  # automatic: the env's own
