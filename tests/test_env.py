"""The gymnasium environment passes gymnasium's checker and scores the student against the map."""

from __future__ import annotations

import numpy as np
from gymnasium.utils.env_checker import check_env

from tinydrive.car.env import TrackEnv


def test_env_passes_gymnasiums_checker():
    check_env(TrackEnv(), skip_render_check=True)


def test_reset_with_a_seed_is_reproducible_and_info_carries_truth_expert_and_exposure():
    a, b = TrackEnv(), TrackEnv()
    la, ia = a.reset(seed=11)
    lb, ib = b.reset(seed=11)
    assert np.array_equal(la, lb)
    for key in ("truth", "expert_state", "expert_exposure_ms", "student_exposure_ms", "light_dn_per_ms"):
        assert key in ia and ia[key] == ib[key]
    assert ia["student_exposure_ms"] == 1.0
    assert ia["expert_line"].shape == (143,)


def test_reward_is_one_exactly_when_the_action_is_the_true_state():
    env = TrackEnv(render_mode="rgb_array")
    line, info = env.reset(seed=1)
    rewards_right, rewards_wrong = [], []
    for i in range(300):
        truth = info["truth"]
        action = truth if i % 2 == 0 else (truth + 1) % 7
        line, reward, terminated, truncated, info = env.step(action)
        (rewards_right if i % 2 == 0 else rewards_wrong).append(reward)
        assert not terminated
    assert set(rewards_right) == {1.0} and set(rewards_wrong) == {0.0}
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3
