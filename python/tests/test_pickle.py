"""Pickling and copy.deepcopy of VecEnv and the adapters: the copy is rebuilt from the config,
the seeds and the actions since the last reset, and plays on exactly as the original."""

import copy
import pickle

import numpy as np
import pytest

import acp_gpu
from conftest import PAPER, require_gpu_or_skip

SMALL = {"env.slots": 10, "env.num_uavs": 3, "env.num_pois": 25, "env.layout": "clustered"}


def roundtrips(env):
    return [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]


def same(a, b):
    """Equal, recursively through dicts and tuples, arrays element for element."""
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, tuple):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    return np.array_equal(a, b)


def play_on(envs, actions):
    """Steps every env with the same actions; all return the same, step after step."""
    for a in actions:
        outs = [e.step(a) for e in envs]
        assert all(same(o, outs[0]) for o in outs[1:])
    return outs[0]


@pytest.mark.parametrize("autoreset", [True, False])
def test_vecenv_mid_episode(autoreset):
    rng = np.random.default_rng(4)
    env = acp_gpu.VecEnv(PAPER, num_envs=3, overrides=SMALL, autoreset=autoreset)
    acts = rng.uniform(-1.2, 1.2, (10, 3, 3, 2)).astype(np.float32)
    env.reset(seed=17)
    for a in acts[:4]:
        env.step(a)
    copies = roundtrips(env)
    for c in copies:
        assert (c.t, c.num_envs, c.num_uavs, c.slots, c.autoreset) == (4, 3, 3, 10, autoreset)
        assert list(c.seeds) == [17, 18, 19]
        assert same(c.metrics(), env.metrics())
    _, _, dones, infos = play_on([env, *copies], acts[4:])
    assert dones.all() and list(infos["seed"]) == [17, 18, 19]
    if autoreset:
        assert all(list(c.seeds) == [20, 21, 22] for c in copies)
    else:
        for c in copies:
            with pytest.raises(ValueError, match="call reset"):
                c.step(acts[0])


def test_vecenv_after_autoreset_and_before_reset():
    """A copy taken in the second round of episodes replays from that round's reset only."""
    rng = np.random.default_rng(5)
    env = acp_gpu.VecEnv(PAPER, num_envs=2, overrides=SMALL)
    acts = rng.uniform(-1, 1, (30, 2, 3, 2)).astype(np.float32)
    env.reset(seed=3)
    for a in acts[:13]:
        env.step(a)
    assert env.t == 3 and list(env.seeds) == [5, 6]
    # The recorded actions are the 3 slots since the automatic reset, not the 13 since reset(3).
    assert len(env.__reduce__()[1][-1]) == 3 * acts[0].nbytes
    c = pickle.loads(pickle.dumps(env))
    assert c.t == 3 and list(c.seeds) == [5, 6]
    play_on([env, c], acts[13:])
    # Never reset: the copy needs a reset too, and then plays as a fresh env.
    fresh = acp_gpu.VecEnv(PAPER, num_envs=2, overrides=SMALL)
    c = pickle.loads(pickle.dumps(fresh))
    with pytest.raises(ValueError, match="call reset"):
        c.step(acts[0])
    assert same(c.reset(8), fresh.reset(8))
    play_on([fresh, c], acts[:12])


def test_gpu_backend():
    """The copy runs on the backend the original runs on, and replays there exactly."""
    require_gpu_or_skip()
    rng = np.random.default_rng(7)
    env = acp_gpu.VecEnv(PAPER, num_envs=2, backend="gpu", overrides=SMALL)
    acts = rng.uniform(-1, 1, (12, 2, 3, 2)).astype(np.float32)
    env.reset(seed=30)
    for a in acts[:6]:
        env.step(a)
    c = pickle.loads(pickle.dumps(env))
    assert c.backend == "gpu" and c.t == 6
    play_on([env, c], acts[6:])


def test_pettingzoo_and_gym_adapters():
    rng = np.random.default_rng(6)
    pz = acp_gpu.parallel_env(config=PAPER, overrides=SMALL)
    pz.reset(seed=2)
    agent_acts = [{a: rng.uniform(-1, 1, 2).astype(np.float32) for a in pz.possible_agents} for _ in range(10)]
    for a in agent_acts[:5]:
        pz.step(a)
    for c in roundtrips(pz):
        assert c.agents == pz.agents and c.env.t == 5
    copies = roundtrips(pz)
    play_on([pz, *copies], agent_acts[5:])
    assert all(c.agents == [] for c in copies)
    want = pz.reset()[0]
    assert all(same(c.reset()[0], want) for c in copies)

    g = acp_gpu.GymEnv(config=PAPER, overrides=SMALL, flat_obs=True)
    g.reset(seed=9)
    acts = rng.uniform(-1, 1, (10, 3, 2)).astype(np.float32)
    for a in acts[:7]:
        g.step(a)
    assert play_on([g, *roundtrips(g)], acts[7:])[3]  # truncated at slot T

    v = acp_gpu.GymVectorEnv(config=PAPER, num_envs=2, overrides=SMALL)
    v.reset(seed=1)
    acts = rng.uniform(-1, 1, (14, 2, 3, 2)).astype(np.float32)
    for a in acts[:4]:
        v.step(a)
    copies = roundtrips(v)
    assert "final_obs" in play_on([v, *copies], acts[4:10])[4]  # slot T, then autoreset
    play_on([v, *copies], acts[10:])


def test_bad_state_is_refused():
    from acp_gpu._pickle import rebuild_vecenv

    env = acp_gpu.VecEnv(PAPER, num_envs=1, overrides=SMALL)
    env.reset(0)
    env.step(np.zeros((1, 3, 2), np.float32))
    fn, state = env.__reduce__()
    assert fn is rebuild_vecenv
    state = list(state)
    with pytest.raises(ValueError, match="version"):
        rebuild_vecenv(99, *state[1:])
    with pytest.raises(ValueError, match="bytes of actions"):
        rebuild_vecenv(*state[:-1], state[-1][:-1])
    with pytest.raises(ValueError, match="config"):
        rebuild_vecenv(state[0], "env = 3", *state[2:])
