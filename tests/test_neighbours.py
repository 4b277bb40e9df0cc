import numpy as np
import pytest

from marine_env.neighbours import candidate_pairs


def test_candidate_pairs_equal_brute_force():
    rng = np.random.default_rng(3)
    for n, radius in ((2, 5.0), (30, 3.0), (200, 1.5)):
        p = rng.uniform(-10, 10, size=(n, 2))
        i, j = np.triu_indices(n, k=1)
        close = np.linalg.norm(p[i] - p[j], axis=1) <= radius
        expected = np.stack([i[close], j[close]], axis=1)
        assert np.array_equal(candidate_pairs(p, radius), expected)


def test_candidate_pairs_bad_input():
    with pytest.raises(ValueError, match="radius"):
        candidate_pairs(np.zeros((3, 2)), -1.0)
    with pytest.raises(ValueError, match="positions"):
        candidate_pairs(np.zeros((3, 3)), 1.0)
    assert candidate_pairs(np.zeros((1, 2)), 1.0).shape == (0, 2)
