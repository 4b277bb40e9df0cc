"""The reverse-speed limit (``shields.rows.speed_limit``): the bound it puts on ``tau_u`` and what
it
does to a vessel told to back away at full thrust."""

from __future__ import annotations

import numpy as np
import pytest

import marine_env
from marine_env.physics import pack_vessel
from marine_env.vessel import DEFAULT_VESSEL, drift
from shields import Shield, ShieldConfig
from shields.resolved import resolve
from shields.rows.speed_limit import surge_floor

VP = pack_vessel(DEFAULT_VESSEL)
TAU_U = DEFAULT_VESSEL.tau_u_max


def floor(states, speed=0.5, gain=10.0):
    out = np.empty(len(states))
    surge_floor(np.ascontiguousarray(states, dtype=np.float64), VP, TAU_U, speed, gain, out)
    return out


def test_the_floor_input_meets_the_barrier_row_exactly_where_it_is_inside_the_box(rng):
    """``u_dot = f_u + tau_u / m11 = -k (u + u_rev)`` at the floor, on random states (speeds at
    and beyond the domain's corners), and the floor is the box's bound where that is outside."""
    states = np.zeros((4000, 6))
    states[:, 2] = rng.uniform(-np.pi, np.pi, 4000)
    states[:, 3:] = rng.uniform([-1.6, -1.0, -2.0], [1.6, 1.0, 2.0], size=(4000, 3))
    a = floor(states)
    u_dot = drift(states, DEFAULT_VESSEL)[:, 3] + a * TAU_U / DEFAULT_VESSEL.m11
    target = -10.0 * (states[:, 3] + 0.5)
    inside = (a > -1.0) & (a < 1.0)
    assert inside.sum() > 400 and (a == -1.0).sum() > 400 and (a == 1.0).sum() > 100
    np.testing.assert_allclose(u_dot[inside], target[inside], atol=1e-9)
    assert np.all(u_dot[a == -1.0] >= target[a == -1.0] - 1e-9)  # the box's bound is looser
    assert np.all(u_dot[a == 1.0] <= target[a == 1.0] + 1e-9)  # full thrust is all there is


def test_the_floor_leaves_full_reverse_thrust_from_any_forward_speed_without_coupling():
    """With ``v r = 0`` (no Coriolis term) the floor is the box's at ``u >= -0.1 m/s``: the
    limit never takes braking away from a vessel moving ahead; it binds from about -0.1 m/s on
    and asks for forward thrust a little below ``-u_rev`` (where the drag alone no longer slows the
    vessel at the rate ``k (u + u_rev)``); off (``u_rev = 0``) it is the box."""
    u = np.linspace(-1.5, 1.5, 301)
    states = np.zeros((len(u), 6))
    states[:, 3] = u
    a = floor(states)
    assert np.all(a[u >= -0.1] == -1.0)
    assert np.all(a[u <= -0.15] > -1.0)
    assert np.all(a[u < -0.6] > 0.0) and np.all(a[u > -0.5] < 0.0)
    assert np.all(floor(states, speed=0.0) == -1.0)


@pytest.mark.parametrize("limit", [1.0, 0.5, 0.0])
def test_a_vessel_told_to_reverse_at_full_thrust_is_held_near_the_limit(limit):
    """Full-reverse proposals through the pure filter (seed 7, no current, no noise): the true
    surge speed stays within 0.05 m/s of ``-u_rev`` at every step with the limit; without it the
    vessel backs beyond 1 m/s (its terminal reverse speed is about 1.4 m/s)."""
    env = Shield(marine_env.parallel_env(n_agents=2, scenario="random", max_time=8.0),
                 ShieldConfig(clf=False, barrier={"reverse_speed": limit}))
    env.reset(seed=7)
    slowest = 0.0
    for _ in range(160):
        _, _, _, _, infos = env.step({a: np.array([-1.0, 0.0]) for a in env.agents})
        slowest = min(slowest, env.unwrapped.state().reshape(-1, 6)[:, 3].min())
    if limit:
        assert -limit - 0.05 <= slowest <= -limit + 0.05
    else:
        assert slowest < -1.0


def test_the_limit_is_keyed_on_eps_by_default_and_bad_values_are_named():
    def limit_at(config, eps, gamma=0.5):
        return resolve(config, eps=eps, dt=0.1, t_bar=10.0, h_bar_gain=1.0,
                       uniform_current=False, gamma=gamma).reverse_speed

    auto = ShieldConfig()  # barrier.reverse_speed=None: automatic
    assert auto.barrier.reverse_speed is None
    assert limit_at(auto, 0.0) == limit_at(auto, 0.25) == 1.0
    assert limit_at(auto, 0.5) == 0.0  # off where the rows' eps margins need reversing
    # above a current of half the limit, twice the current: astern over ground against it
    assert limit_at(auto, 0.0, gamma=1.0) == 2.0 and limit_at(auto, 0.0, gamma=0.0) == 1.0
    assert limit_at(auto, 0.3, gamma=1.0) > limit_at(auto, 0.2, gamma=1.0)
    assert limit_at(ShieldConfig(barrier={"reverse_speed": 0.0}), 0.0) == 0.0
    assert limit_at(ShieldConfig(barrier={"reverse_speed": 0.8}), 0.5) == 0.8
    for bad in ({"reverse_speed": -0.1}, {"reverse_speed": float("nan")}, {"reverse_gain": 0.0},
                {"reverse_speed": "fast"}):
        name = next(iter(bad))
        with pytest.raises(ValueError, match=f"ShieldConfig.barrier.{name}="):
            ShieldConfig(barrier=bad)
