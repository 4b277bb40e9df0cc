"""Whole shielded episodes, bit for bit: the digest of observations, applied actions, rewards and
infos (``tests/episode_digest.py``) of fixed seeds in every mode (centralized with and without
CLF rows, the paper's scenario, decentralized) equals the recorded one. A change to the code
that alters any episode fails here; one that means to (a new default, a fixed bug) records the
new digests and says why in the changelog.

The digests are of float bits, recorded on x86-64 with the wheels ``pyproject.toml`` resolves
today (numpy 2.4, numba 0.68)."""

import pytest

from tests.episode_digest import episode_digest

RECORDED = {
    "centralized": ["029480d498058e4745aa71a33281a9921386b2215dce73549a602078bc82e31e",
                    "c4775fc2e3264da6cc2e4d6c12991f596313d821b25ef18160f5c9483154908b"],
    "centralized_random": ["0e71a2b9e15cdc2afefd671a46be6bfe425e0c3cd0ceda60d419f17a8b851729",
                           "4030157b54678d536c0b718d46233c63e5b1257a125dc7048d2a72984186b276"],
    "paper": ["617ceb5c6281080ccad1390a802253295f250fe4e9d605a81a43d81f62296f3e",
              "9dd9be450a765f0c524a99c7438734f1410627af9f6045209e7273af9f738cfe"],
    "filter_only": ["20e1abefe0a638ed36a61a0d0eee9824c56279b9817f95462d917895cdea3404",
                    "8f51acd398f33eea34ed8ef5f586638241ab9d8f4dc69f980f2d9bf7fe3854e9"],
    "decentralized": ["a2d342fc975a80ab031f9bf32083643cb28e82fd13709f8e0e4a40e3b091111c",
                      "04acfacd6b99df780e62ab35e5fb9a45e1c17eba3cec26ef061f6b6cb66e358c"],
}
SEEDS = (3, 11)


@pytest.mark.parametrize("case", sorted(RECORDED))
def test_episodes_equal_their_recorded_digest(case):
    assert [episode_digest(case, seed) for seed in SEEDS] == RECORDED[case]
