"""flat_obs=True: a float32 Box observation, the Dict's arrays concatenated in FLAT_KEYS order
(= gymnasium.spaces.flatten of the Dict), for wrappers that need a Box."""

import numpy as np
import pytest

import acp_gpu
from acp_gpu.spaces import FLAT_KEYS
from conftest import PAPER

SMALL = {"env.slots": 8, "env.num_uavs": 3, "env.num_pois": 25}
N, M, K = 3, 2, 25
D = N * M * 5 + N * M + K * 4 + N * K + N * 5  # nbr_feat, nbr_mask, poi_feat, poi_mask, self_feat


def test_flat_keys_are_the_dict_order():
    from gymnasium import spaces

    env = acp_gpu.GymEnv(config=PAPER, overrides=SMALL)
    assert FLAT_KEYS == tuple(env.observation_space.keys()) == tuple(sorted(acp_gpu.OBS_KEYS))
    assert spaces.flatdim(env.observation_space) == D


def test_gym_env_flat_box():
    from gymnasium import spaces
    from gymnasium.utils.env_checker import check_env

    flat = acp_gpu.GymEnv(config=PAPER, overrides=SMALL, flat_obs=True)
    plain = acp_gpu.GymEnv(config=PAPER, overrides=SMALL)
    box = flat.observation_space
    assert isinstance(box, spaces.Box) and box.shape == (D,) and box.dtype == np.float32
    check_env(flat, skip_render_check=True)
    o, _ = flat.reset(seed=4)
    d, _ = plain.reset(seed=4)
    rng = np.random.default_rng(2)
    for t in range(8):
        assert o.shape == box.shape and o.dtype == box.dtype and box.contains(o)
        assert np.array_equal(o, np.concatenate([d[k].ravel() for k in FLAT_KEYS]))
        assert np.array_equal(o, spaces.flatten(plain.observation_space, d))
        parts = spaces.unflatten(flat.dict_observation_space, o)
        assert all(np.array_equal(parts[k], d[k]) for k in d)
        a = rng.uniform(-1, 1, (3, 2)).astype(np.float32)
        o, r, term, trunc, _ = flat.step(a)
        d, r2, _, _, _ = plain.step(a)
        assert r == r2
    assert trunc


def test_gym_vector_env_flat():
    env = acp_gpu.GymVectorEnv(config=PAPER, num_envs=2, overrides=SMALL, flat_obs=True)
    plain = acp_gpu.GymVectorEnv(config=PAPER, num_envs=2, overrides=SMALL)
    assert env.single_observation_space.shape == (D,) and env.observation_space.shape == (2, D)
    o, _ = env.reset(seed=1)
    d, _ = plain.reset(seed=1)
    for t in range(8):
        assert env.observation_space.contains(o)
        for e in range(2):
            assert np.array_equal(o[e], np.concatenate([d[k][e].ravel() for k in FLAT_KEYS]))
        a = env.action_space.sample()
        o, _, _, trunc, infos = env.step(a)
        d, _, _, _, pinfos = plain.step(a)
    assert trunc.all()
    assert infos["final_obs"].shape == (2, D)
    assert np.array_equal(infos["final_obs"][1], np.concatenate([pinfos["final_obs"][k][1].ravel() for k in FLAT_KEYS]))


@pytest.mark.parametrize("seed", [0, 5])
def test_pettingzoo_flat(seed):
    from pettingzoo.test import parallel_api_test

    m_agent = M * 5 + M + K * 4 + K + 5
    env = acp_gpu.parallel_env(config=PAPER, overrides=SMALL, flat_obs=True)
    plain = acp_gpu.parallel_env(config=PAPER, overrides=SMALL)
    assert env.observation_space("uav_0").shape == (m_agent,)
    o, _ = env.reset(seed=seed)
    d, _ = plain.reset(seed=seed)
    for t in range(8):
        for a in env.agents:
            assert o[a].dtype == np.float32 and env.observation_space(a).contains(o[a])
            assert np.array_equal(o[a], np.concatenate([d[a][k].ravel() for k in FLAT_KEYS]))
        acts = {a: env.action_space(a).sample() for a in env.agents}
        o, *_ = env.step(acts)
        d, *_ = plain.step(acts)
    parallel_api_test(acp_gpu.parallel_env(config=PAPER, overrides=SMALL, flat_obs=True), num_cycles=20)
