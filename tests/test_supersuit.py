"""SuperSuit's vector copies of the env (``concat_vec_envs_v1``, in process and on two worker
processes) start different episodes: unseeded, each copy draws its first scenario from fresh OS
entropy; seeded with ``venv.reset(seed=s)``, copy ``k`` is reset with ``s + k`` (SuperSuit's
convention), reproducibly. The env's own convention (``MarineVehiclesEnv``, "Seeding") first:
copies of an env never seeded differ, copies of a seeded env continue its stream."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest

import marine_env

KW = dict(n_agents=4, scenario="random", max_cycles=20)
COPIERS = [lambda env: pickle.loads(pickle.dumps(env)), copy.deepcopy]


def _first_obs(env, seed=None) -> bytes:
    obs, _ = env.reset(seed=seed)
    return np.stack([obs[a] for a in env.possible_agents]).tobytes()


@pytest.mark.parametrize("copier", COPIERS, ids=["pickle", "deepcopy"])
def test_copies_of_an_unseeded_env_start_different_episodes(copier):
    env = marine_env.parallel_env(**KW)
    copies = [copier(env) for _ in range(3)]
    assert len({_first_obs(c) for c in [env, *copies]}) == 4
    env.reset()
    later = copier(env)  # copied after a reset too
    assert _first_obs(env) != _first_obs(later)


@pytest.mark.parametrize("copier", COPIERS, ids=["pickle", "deepcopy"])
def test_copies_of_a_seeded_env_continue_its_stream(copier):
    env = marine_env.parallel_env(**KW)
    env.reset(seed=11)
    twin = copier(env)
    assert _first_obs(env) == _first_obs(twin)  # the next episode of seed 11's stream
    assert _first_obs(env, seed=12) == _first_obs(twin, seed=12)


def _venv(copies: int, num_cpus: int):
    supersuit = pytest.importorskip("supersuit")
    markov = supersuit.pettingzoo_env_to_vec_env_v1(marine_env.parallel_env(**KW))
    return supersuit.concat_vec_envs_v1(markov, copies, num_cpus=num_cpus)


def _starts(obs: np.ndarray, copies: int) -> list[bytes]:
    """One fingerprint per copy: the first observations of its agents."""
    n = KW["n_agents"]
    return [obs[k * n:(k + 1) * n].tobytes() for k in range(copies)]


@pytest.mark.parametrize("num_cpus", [0, 2])
def test_unseeded_copies_start_different_scenarios(num_cpus):
    venv = _venv(2 if num_cpus else 3, num_cpus)
    try:
        obs, _ = venv.reset()
        starts = _starts(obs, venv.num_envs // KW["n_agents"])
        assert len(set(starts)) == len(starts), "copies reset to the same scenario"
        obs, _ = venv.reset()  # the next episodes differ too
        again = _starts(obs, len(starts))
        assert len(set(again) | set(starts)) == 2 * len(starts), "a scenario came back"
    finally:
        venv.close()


@pytest.mark.parametrize("num_cpus", [0, 2])
def test_a_seeded_reset_is_reproducible_and_differs_per_copy(num_cpus):
    copies = 2 if num_cpus else 3
    venv = _venv(copies, num_cpus)
    try:
        first, _ = venv.reset(seed=7)
        starts = _starts(first, copies)
        assert len(set(starts)) == copies
        venv.reset()
        again, _ = venv.reset(seed=7)
        np.testing.assert_array_equal(again, first)
        for k in range(copies):  # copy k is the env reset with seed 7 + k
            single = marine_env.parallel_env(**KW)
            obs, _ = single.reset(seed=7 + k)
            expected = np.stack([obs[a] for a in single.possible_agents])
            np.testing.assert_array_equal(first[k * KW["n_agents"]:(k + 1) * KW["n_agents"]],
                                          expected)
    finally:
        venv.close()


def test_two_processes_holding_two_copies_each_get_overlapping_seeds():
    """SuperSuit's own limit, documented: with ``num_cpus >= 2`` process ``i`` is reset with
    ``s + i`` and its ``j``-th copy with ``s + i + j``, so copies overlap unless each process holds
    one copy. Should SuperSuit change this, this test says so."""
    venv = _venv(4, 2)
    try:
        obs, _ = venv.reset(seed=7)
        starts = _starts(obs, 4)
        assert starts[1] == starts[2] and len(set(starts)) == 3
    finally:
        venv.close()


def test_sb3_copies_seeded_through_the_inner_vector_env_are_reproducible():
    """SuperSuit's vector env has no ``seed()`` (SB3's ``PPO(seed=...)`` calls it): seeding the
    inner one makes SB3's own unseeded resets continue each copy's stream, reproducibly."""
    supersuit = pytest.importorskip("supersuit")
    pytest.importorskip("stable_baselines3")

    def first_two_episodes():
        markov = supersuit.pettingzoo_env_to_vec_env_v1(marine_env.parallel_env(**KW))
        venv = supersuit.concat_vec_envs_v1(markov, 2, base_class="stable_baselines3")
        venv.venv.reset(seed=3)
        obs = venv.reset(), venv.reset()
        venv.close()
        return obs

    a, b = first_two_episodes(), first_two_episodes()
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert len(set(_starts(a[0], 2))) == 2 and not np.array_equal(a[0], a[1])
