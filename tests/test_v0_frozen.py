"""The -v0 environments are the paper's reproduction and stay frozen.

tests/data/v0_reference.npz holds seeded trajectories recorded with the code that
defined -v0, before the simulation layer (tests/data/make_v0_reference.py is the
recipe); the environments must still produce them. The tolerance admits float32 rounding in the cameras' geometry on other
CPUs, not a change of behaviour.
"""

from pathlib import Path

import numpy as np
import pytest
from loading import load_file

DATA = Path(__file__).parent / "data"
_recipe = load_file(DATA / "make_v0_reference.py")
trajectory = _recipe.trajectory
REFERENCE = np.load(DATA / "v0_reference.npz")


@pytest.mark.parametrize(("env_id", "key"), [("fourws/CropRowNav-v0", "nav"), ("fourws/RowTracking-v0", "row")])
@pytest.mark.parametrize("seed", range(3))
def test_v0_reproduces_its_recorded_trajectories(env_id, key, seed):
    obs, rewards = trajectory(env_id, seed, 200)
    want_obs, want_rewards = REFERENCE[f"{key}_{seed}_obs"], REFERENCE[f"{key}_{seed}_rew"]
    assert obs.shape == want_obs.shape and rewards.shape == want_rewards.shape
    np.testing.assert_allclose(obs, want_obs, rtol=0, atol=1e-5)
    np.testing.assert_allclose(rewards, want_rewards, rtol=0, atol=1e-6)
