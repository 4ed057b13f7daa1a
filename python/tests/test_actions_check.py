"""The adapters refuse bad actions as PettingZoo's own envs do, in VecEnv.step's words: missing or
unknown agents, wrong shapes, non-numeric dtypes, NaN and infinity raise ValueError before
anything is stepped (never numpy's reshape messages)."""

import numpy as np
import pytest

import acp_gpu
from conftest import PAPER

SMALL = {"env.slots": 6, "env.num_uavs": 3, "env.num_pois": 25}


def vecenv_error(env, actions):
    with pytest.raises(ValueError) as e:
        env.step(actions)
    return str(e.value)


def test_vecenv_step_errors():
    """What the adapters mirror: VecEnv.step's own messages."""
    env = acp_gpu.VecEnv(PAPER, num_envs=2, overrides=SMALL)
    env.reset(0)
    ok = np.zeros((2, 3, 2), np.float32)
    assert vecenv_error(env, ok[:, :2]) == "actions: shape [2, 2, 2], expected [num_envs, num_uavs, 2] = [2, 3, 2]"
    assert vecenv_error(env, ok.astype(np.float64)).startswith("actions: dtype float64, expected float32")
    bad = ok.copy()
    bad[1, 2, 1] = np.nan
    assert vecenv_error(env, bad).startswith("actions[1, 2, 1] = NaN: actions must be finite")
    assert "got list" in vecenv_error(env, ok.tolist())
    assert env.t == 0


def test_pettingzoo_missing_and_unknown_agents():
    env = acp_gpu.parallel_env(config=PAPER, overrides=SMALL)
    env.reset(seed=3)
    a = np.zeros(2, np.float32)
    with pytest.raises(ValueError, match=r"no action for agent `uav_1`: step takes one action per live agent"):
        env.step({"uav_0": a, "uav_2": a})
    with pytest.raises(ValueError, match=r"no action for agents `uav_0`, `uav_1`, `uav_2`"):
        env.step({})
    with pytest.raises(ValueError, match=r"unknown agent `uav_3`"):
        env.step({"uav_0": a, "uav_1": a, "uav_2": a, "uav_3": a})
    with pytest.raises(ValueError, match=r"unknown agent `0`"):
        env.step({0: a, "uav_1": a, "uav_2": a})
    # Nothing was stepped: the episode still has its T slots.
    assert env.env.t == 0
    for _ in range(6):
        env.step({f"uav_{i}": a for i in range(3)})
    assert env.agents == []


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.zeros(3, np.float32), r"actions\['uav_1'\]: shape \[3\], expected \(speed, heading\) = \[2\]"),
        (np.zeros((1, 2), np.float32), r"actions\['uav_1'\]: shape \[1, 2\], expected"),
        (0.5, r"actions\['uav_1'\]: shape \[\], expected"),
        (np.array(["a", "b"]), r"actions\['uav_1'\]: dtype <U1, expected float32"),
        (np.array([True, False]), r"actions\['uav_1'\]: dtype bool, expected float32"),
        (np.array([0.1, np.inf]), r"actions\['uav_1'\]\[1\] = inf: actions must be finite"),
        (np.array([np.nan, 0.0], np.float32), r"actions\['uav_1'\]\[0\] = NaN: actions must be finite"),
        (np.array([1e300, 0.0]), r"actions\['uav_1'\]\[0\] = 1e\+300 \(inf as float32\): actions must be finite"),
        ([[0.1], [0.2, 0.3]], r"actions\['uav_1'\]: expected a numpy float32 array of shape \[2\], got list"),
    ],
)
def test_pettingzoo_bad_action(bad, match):
    env = acp_gpu.parallel_env(config=PAPER, overrides=SMALL)
    env.reset(seed=3)
    a = np.zeros(2, np.float32)
    with pytest.raises(ValueError, match=match):
        env.step({"uav_0": a, "uav_1": bad, "uav_2": a})
    assert env.env.t == 0
    # Lists and other numeric dtypes are converted, as Gymnasium's Box does.
    env.step({"uav_0": [0.5, -0.5], "uav_1": np.array([1, 0]), "uav_2": a.astype(np.float64)})
    assert env.env.t == 1


@pytest.mark.parametrize(
    "make, shape, dims",
    [
        (lambda: acp_gpu.GymEnv(config=PAPER, overrides=SMALL), (3, 2), "[num_uavs, 2]"),
        (lambda: acp_gpu.GymVectorEnv(config=PAPER, num_envs=2, overrides=SMALL), (2, 3, 2), "[num_envs, num_uavs, 2]"),
    ],
)
def test_gymnasium_bad_action(make, shape, dims):
    env = make()
    env.reset(seed=1)
    name = "action" if len(shape) == 2 else "actions"
    short = np.zeros(shape[:-1] + (1,), np.float32)
    want = f"{name}: shape {list(short.shape)}, expected {dims} = {list(shape)}"
    with pytest.raises(ValueError) as e:
        env.step(short)
    assert str(e.value) == want
    with pytest.raises(ValueError, match=rf"^{name}: shape \[{int(np.prod(shape))}\], expected"):
        env.step(np.zeros(int(np.prod(shape)), np.float32))  # right size, wrong shape: no reshape
    with pytest.raises(ValueError, match=rf"^{name}: dtype object, expected float32"):
        env.step(np.full(shape, None))
    bad = np.zeros(shape)
    bad[(0,) * (len(shape) - 1) + (1,)] = -np.inf
    at = ", ".join(["0"] * (len(shape) - 1) + ["1"])
    with pytest.raises(ValueError, match=rf"^{name}\[{at}\] = -inf: actions must be finite"):
        env.step(bad)
    assert env.env.t == 0
    env.step(np.zeros(shape))  # float64 is converted
    assert env.env.t == 1


def test_gym_vector_errors_are_vecenv_errors():
    """The vector adapter's messages are VecEnv.step's, word for word."""
    gym_env = acp_gpu.GymVectorEnv(config=PAPER, num_envs=2, overrides=SMALL)
    gym_env.reset(seed=1)
    vec = acp_gpu.VecEnv(PAPER, num_envs=2, overrides=SMALL)
    vec.reset(1)
    nan = np.zeros((2, 3, 2), np.float32)
    nan[1, 0, 1] = np.nan
    for bad in (np.zeros((2, 3), np.float32), np.zeros((2, 3, 2), "U1"), nan):
        with pytest.raises(ValueError) as e:
            gym_env.step(bad)
        assert str(e.value) == vecenv_error(vec, bad)
