"""Seeded fuzzing of every way an action reaches the env: the parallel env, its AEC form and
``Shield(env)``. Every bad input must raise ``ValueError``/``TypeError`` naming the agent and the
problem, and the trajectory around it must be bit-identical to a fresh env's with the same seed
and the same good actions (a rejected input changes nothing: state, time, random generators).
Good actions are also presented in other accepted forms (lists, tuples, int/uint/float dtypes,
torch tensors with ``requires_grad``) that must act exactly as their float64 value.
"""

from __future__ import annotations

import importlib.util
from collections import Counter

import numpy as np
import pytest
from test_env import _assert_identical

import marine_env
from shields import Shield

HAS_TORCH = importlib.util.find_spec("torch") is not None
WALL_CLOCK = {"solve_time", "solver_time", "shield_solve_time"}  # the shield's timings


# -- bad single-agent actions: (problem, generator(rng) -> value, words the error must hold) ---
def _shape(rng):
    shapes = [(), (0,), (1,), (3,), (5,), (2, 1), (1, 2), (2, 2), (0, 2)]
    return np.zeros(shapes[rng.integers(len(shapes))]) + rng.uniform(-1, 1)


def _nonfinite(rng):
    value = rng.uniform(-1, 1, 2).astype(rng.choice(["float16", "float32", "float64"]))
    value[rng.integers(2)] = rng.choice([np.nan, np.inf, -np.inf])
    return value if rng.random() < 0.7 else value.tolist()


def _longdouble_overflow(rng):  # finite as longdouble, inf once cast to float64
    value = np.zeros(2, dtype=np.longdouble)
    value[rng.integers(2)] = np.longdouble(10) ** int(rng.integers(400, 4000))
    return value


def _huge_int(rng):
    value = [0, 0]
    value[rng.integers(2)] = int(rng.choice([-1, 1])) * 10 ** int(rng.integers(309, 2000))
    return value


def _strings(rng):
    numbers = rng.uniform(-1, 1, 2)
    forms = [[str(x) for x in numbers], np.array([str(x) for x in numbers]), str(numbers[0]),
             [str(numbers[0]), float(numbers[1])]]
    return forms[rng.integers(len(forms))]


def _bytes(rng):
    forms = [[b"1", b"0"], np.array([b"0.5", b"0.1"]), b"\x00\x01", [b"1", 0.0]]
    return forms[rng.integers(len(forms))]


def _bools(rng):
    pair = rng.random(2) < 0.5
    forms = [pair, pair.tolist(), [bool(pair[0]), float(rng.uniform(-1, 1))],
             [np.bool_(pair[0]), 0.5], (True, False)]
    return forms[rng.integers(len(forms))]


def _complex(rng):
    value = rng.uniform(-1, 1, 2) + 1j * rng.uniform(-1, 1, 2)
    forms = [value, value.astype(np.complex64), value.tolist(), [complex(value[0]), 0.0]]
    return forms[rng.integers(len(forms))]


def _datetime(rng):
    unit = rng.choice(["s", "ms", "D", "Y"])
    return np.array(rng.integers(-10**6, 10**6, 2), dtype=f"datetime64[{unit}]")


def _timedelta(rng):
    unit = rng.choice(["s", "ns", "h"])
    return np.array(rng.integers(-10**12, 10**12, 2), dtype=f"timedelta64[{unit}]")


def _objects(rng):
    forms = [np.array([object(), object()]), [None, 0.5], [{}, 0.0], object(), {"a": 1},
             np.array([1.5, None], dtype=object)]
    return forms[rng.integers(len(forms))]


BAD = [("shape", _shape, ["shape"]), ("nonfinite", _nonfinite, ["NaN or inf"]),
       ("longdouble", _longdouble_overflow, ["NaN or inf"]), ("huge_int", _huge_int, ["too large"]),
       ("string", _strings, ["string"]), ("bytes", _bytes, ["bytes"]), ("bool", _bools, ["bool"]),
       ("complex", _complex, ["complex"]), ("datetime", _datetime, ["datetime64"]),
       ("timedelta", _timedelta, ["timedelta64"]), ("object", _objects, ["expected numbers"]),
       ("none", lambda rng: None, ["None"])]
if HAS_TORCH:
    def _torch_bad(rng):
        import torch

        forms = [(torch.tensor([0.5 + 1j, 0.0]), "complex"), (torch.tensor([True, False]), "bool"),
                 (torch.tensor([np.nan, 0.0], requires_grad=True), "NaN or inf"),
                 (torch.zeros(3, requires_grad=True), "shape")]
        return forms[rng.integers(len(forms))]

    BAD.append(("torch", _torch_bad, None))  # the words come with the value


def bad_action(rng):
    """(problem, value, words) of one random bad single-agent action."""
    problem, make, words = BAD[rng.integers(len(BAD))]
    value = make(rng)
    if words is None:
        value, word = value
        words = [word]
    return problem, value, words


def good_form(action: np.ndarray, rng):
    """``action`` (float64) in another accepted form with exactly the same float64 value."""
    choice = rng.integers(6 if HAS_TORCH else 5)
    if choice == 0:
        return action.tolist()
    if choice == 1:
        return tuple(action.tolist())
    if choice == 2:
        return action.astype(np.longdouble)
    if choice == 3:
        return [np.float64(x) for x in action]
    if choice == 4:
        return action.copy()
    import torch

    return torch.tensor(action, dtype=torch.float64, requires_grad=True)


def bad_joint(agents: list[str], rng):
    """(problem, joint action, words): one bad agent among good ones, or a bad dict."""
    good = {a: rng.uniform(-1, 1, 2) for a in agents}
    roll = rng.random()
    if roll < 0.06:
        victim = agents[rng.integers(len(agents))]
        return "missing", {a: v for a, v in good.items() if a != victim}, ["missing", victim]
    if roll < 0.12:
        name = str(rng.choice(["vessel_99", "boat_0", "", "Vessel_0"]))
        return "unknown", {**good, name: np.zeros(2)}, ["unknown", repr(name)]
    if roll < 0.16:
        forms = [list(good.values()), None, np.zeros((len(agents), 2)), tuple(good)]
        return "not_a_dict", forms[rng.integers(len(forms))], ["dict"]
    victim = agents[rng.integers(len(agents))]
    problem, value, words = bad_action(rng)
    return problem, {**good, victim: value}, [victim, *words]


def _expect_rejected(step, value, words, counts: Counter, problem: str) -> None:
    with pytest.raises((ValueError, TypeError)) as err:
        step(value)
    for word in words:
        assert word in str(err.value), (problem, word, str(err.value))
    counts[problem] += 1


def _strip_wall_clock(out):
    if isinstance(out, dict):
        return {k: _strip_wall_clock(v) for k, v in out.items() if k not in WALL_CLOCK}
    if isinstance(out, tuple):
        return tuple(_strip_wall_clock(v) for v in out)
    return out


# -- the parallel env and Shield(env) ----------------------------------------------------------
KWARGS = dict(scenario="random", current="time_varying", gamma=0.4, noise="uniform", eps=0.3)


def _fuzz_parallel(make, seed: int, steps: int, per_step: float, counts: Counter) -> None:
    env, ref = make(), make()
    _assert_identical(env.reset(seed=seed), ref.reset(seed=seed))
    rng, act_rng = np.random.default_rng([seed, 1]), np.random.default_rng([seed, 2])
    for _ in range(steps):
        if not env.agents:
            _assert_identical(env.reset(seed=seed + 1), ref.reset(seed=seed + 1))
        for _ in range(rng.poisson(per_step)):
            problem, joint, words = bad_joint(env.agents, rng)
            _expect_rejected(env.step, joint, words, counts, problem)
        good = {a: act_rng.uniform(-1.3, 1.3, 2) for a in env.agents}
        shown = {a: good_form(v, rng) for a, v in good.items()}
        _assert_identical(_strip_wall_clock(env.step(shown)), _strip_wall_clock(ref.step(good)))
        assert np.array_equal(env.state(), ref.state())


def test_fuzz_parallel_env():
    counts = Counter()
    for seed in (101, 202):
        _fuzz_parallel(lambda: marine_env.parallel_env(**KWARGS, max_cycles=60), seed, 150, 8.0,
                       counts)
    assert sum(counts.values()) >= 2000, counts
    assert {p for p, _, _ in BAD} <= set(counts) and {"missing", "unknown"} <= set(counts)
    print(f"\nparallel env: {sum(counts.values())} bad inputs rejected {dict(counts)}")


def test_fuzz_shield():
    counts = Counter()
    _fuzz_parallel(lambda: Shield(marine_env.parallel_env(**KWARGS, max_cycles=40)), 303, 60,
                   15.0, counts)
    assert sum(counts.values()) >= 700, counts
    assert {p for p, _, _ in BAD} <= set(counts)
    print(f"\nShield(env): {sum(counts.values())} bad inputs rejected {dict(counts)}")


# -- the AEC form ------------------------------------------------------------------------------
def test_fuzz_aec_env():
    """Each agent's action is checked at that agent's own turn (first, middle or last), before
    it is buffered; the turn is then retried with a good action. After truncation a non-None
    action is rejected too."""
    counts = Counter()
    env, ref = (marine_env.env(**KWARGS, max_cycles=25) for _ in range(2))
    rng, act_rng = np.random.default_rng(404), np.random.default_rng(405)
    for episode in range(4):
        env.reset(seed=500 + episode)
        ref.reset(seed=500 + episode)
        for agent, ref_agent in zip(env.agent_iter(), ref.agent_iter(), strict=True):
            assert agent == ref_agent
            _assert_identical(env.last(), ref.last())
            if env.terminations[agent] or env.truncations[agent]:
                _expect_rejected(env.step, np.zeros(2), [agent, "must be None"], counts, "dead")
                env.step(None)
                ref.step(None)
                continue
            for _ in range(rng.poisson(6.0)):
                problem, value, words = bad_action(rng)
                _expect_rejected(env.step, value, [agent, *words], counts, problem)
            good = act_rng.uniform(-1.3, 1.3, 2)
            env.step(good_form(good, rng))
            ref.step(good)
            assert np.array_equal(env.state(), ref.state())
    assert sum(counts.values()) >= 1500, counts
    assert {p for p, _, _ in BAD} | {"dead"} <= set(counts)
    print(f"\nAEC env: {sum(counts.values())} bad inputs rejected {dict(counts)}")
