"""The PettingZoo and Gymnasium adapters pass their libraries' own API checkers."""

import numpy as np
import pytest

import acp_gpu
from conftest import PAPER

SMALL = {"env.slots": 12, "env.num_uavs": 3, "env.num_pois": 25}


def test_pettingzoo_parallel_api():
    from pettingzoo.test import parallel_api_test

    env = acp_gpu.parallel_env(config=PAPER, overrides=SMALL)
    parallel_api_test(env, num_cycles=40)


def test_pettingzoo_episode_matches_vecenv():
    env = acp_gpu.parallel_env(config=PAPER, overrides=SMALL)
    obs, _ = env.reset(seed=9)
    assert env.agents == ["uav_0", "uav_1", "uav_2"]
    vec = acp_gpu.VecEnv(PAPER, num_envs=1, overrides=SMALL)
    vobs = vec.reset(9)
    assert np.array_equal(obs["uav_1"]["poi_mask"], vobs["poi_mask"][0, 1])
    rng = np.random.default_rng(1)
    for t in range(12):
        a = rng.uniform(-1, 1, (1, 3, 2)).astype(np.float32)
        obs, rew, term, trunc, info = env.step({f"uav_{i}": a[0, i] for i in range(3)})
        _, vr, vd, vi = vec.step(a)
        assert [rew[f"uav_{i}"] for i in range(3)] == list(vr[0])
    assert all(trunc.values()) and not any(term.values()) and env.agents == []
    assert info["uav_0"]["episode"]["acs"] == vi["acs"][0]
    with pytest.raises(ValueError, match="unknown agent"):
        env.reset(seed=0)
        env.step({"uav_7": np.zeros(2, np.float32)})


def test_gymnasium_env_checker():
    from gymnasium.utils.env_checker import check_env

    env = acp_gpu.GymEnv(config=PAPER, overrides=SMALL)
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=2)
    assert env.observation_space.contains(obs)
    for _ in range(12):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs) and isinstance(r, float)
    assert trunc and not term and "acs" in info


def test_gymnasium_vector_env():
    env = acp_gpu.GymVectorEnv(config=PAPER, num_envs=4, overrides=SMALL)
    obs, _ = env.reset(seed=20)
    assert env.observation_space.contains(obs)
    for t in range(12):
        obs, r, term, trunc, infos = env.step(env.action_space.sample())
        assert r.shape == (4,) and env.observation_space.contains(obs)
    assert trunc.all() and not term.any()
    assert infos["_final_obs"].all() and list(infos["final_info"]["seed"]) == [20, 21, 22, 23]
    assert env.single_observation_space.contains({k: v[0] for k, v in infos["final_obs"].items()})
