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
    "centralized": ["426f4da4ac698bbe31a240d0688eddcd211db535363f4457531c9268460b2f07",
                    "0d52b35ee701b03448a8d7af0504568b62ee7d9dc1f1a02d5d563d6787562248"],
    "centralized_random": ["33a2f54d5b70873a528b2d01a92c973c4ee4bd933fd9aaebed153edd68c2a6d4",
                           "805ee315a8bb63bb247221fb2530c2fac6a731b3d369caa83f3b64d2e7bd9f9c"],
    "paper": ["782a0e5bae90d960901305f595b4734d7bbf56213abc040c6859fe5203f7a6d4",
              "66a10cbd72e1093f96c1ce21810755727ea7e9906a8d5b2f4780902c5c2cddcb"],
    "filter_only": ["b9a19caa2ef5e1ead541b553a07febf92d97f5dd616763fc25c76d2f56852dc4",
                    "9a01dc21da3015bf9f827f1b2234cecce5803d388915dc7a5b5018379dfcd6a2"],
    "decentralized": ["8e0e5f30ec348d38360d45c7101161cf29d617ee489d29275ef51c28590127e4",
                      "5572772fa59b2d9ab1ec9ac840321af6ab5e3250ddc3bcc2c7e0e27d726c1dea"],
}
SEEDS = (3, 11)


@pytest.mark.parametrize("case", sorted(RECORDED))
def test_episodes_equal_their_recorded_digest(case):
    assert [episode_digest(case, seed) for seed in SEEDS] == RECORDED[case]
