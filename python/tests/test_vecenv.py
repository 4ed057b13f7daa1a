"""VecEnv: shapes and layout, determinism, autoreset, errors as ValueError with the CLI's words."""

import numpy as np
import pytest

import acp_gpu
from conftest import PAPER, ticks_during

SMALL = {"env.slots": 8}


def rand_actions(env, rng):
    return rng.uniform(-1, 1, (env.num_envs, env.num_uavs, 2)).astype(np.float32)


def test_shapes_and_layout():
    env = acp_gpu.VecEnv(PAPER, num_envs=3, overrides={"env.num_uavs": 4, "env.num_pois": 49, **SMALL})
    obs = env.reset(5)
    shapes = {k: v.shape for k, v in obs.items()}
    assert shapes == {
        "self_feat": (3, 4, 5),
        "nbr_feat": (3, 4, 3, 5),
        "nbr_mask": (3, 4, 3),
        "poi_feat": (3, 49, 4),
        "poi_mask": (3, 4, 49),
    }
    assert shapes == {k: tuple(v) for k, v in env.obs_shapes().items()}
    assert all(v.dtype == np.float32 and v.flags.c_contiguous for v in obs.values())
    assert list(env.seeds) == [5, 6, 7]
    # After reset: full batteries, t/T = 0, no coverage yet (docs/MODEL.md).
    assert np.all(obs["self_feat"][..., 0] == 1.0) and np.all(obs["self_feat"][..., 4] == 0.0)
    assert np.all(obs["poi_feat"][..., 2] == 0.0)
    # Neighbour slot s of UAV i holds UAV j = s (s < i) or s + 1 (docs/MODEL.md).
    sf, nf = obs["self_feat"], obs["nbr_feat"]
    assert np.array_equal(nf[:, 2, 1], sf[:, 1]) and np.array_equal(nf[:, 1, 1], sf[:, 2])
    obs, rew, dones, infos = env.step(np.zeros((3, 4, 2), np.float32))
    assert rew.shape == (3, 4) and rew.dtype == np.float32
    assert dones.shape == (3,) and not dones.any() and infos == {}
    assert np.allclose(obs["self_feat"][..., 4], 1 / 8)


def test_same_seed_same_episode_and_autoreset():
    rng = np.random.default_rng(0)
    env = acp_gpu.VecEnv(PAPER, num_envs=4, overrides=SMALL)
    acts = [rand_actions(env, rng) for _ in range(8)]

    def play(e):
        o = e.reset(11)
        out = []
        for a in acts:
            o, r, d, i = e.step(a)
            out.append((o, r, d, i))
        return out

    a, b = play(env), play(acp_gpu.VecEnv(PAPER, num_envs=4, overrides=SMALL))
    for (oa, ra, da, _), (ob, rb, db, _) in zip(a, b):
        assert np.array_equal(ra, rb) and np.array_equal(da, db)
        assert all(np.array_equal(oa[k], ob[k]) for k in oa)
    obs, _, dones, infos = a[-1]
    assert dones.all()
    assert list(infos["seed"]) == [11, 12, 13, 14]
    for k in ("acs", "fairness", "return", "failed", "energy_used_j", "lost", "depleted", "out_of_area"):
        assert infos[k].shape[0] == 4, k
    assert infos["energy_used_j"].shape == (4, env.num_uavs)
    # Same-step autoreset: the next round of episodes (seeds 15..18) has begun.
    assert list(env.seeds) == [15, 16, 17, 18] and env.t == 0
    assert np.all(obs["self_feat"][..., 4] == 0.0)
    assert np.allclose(infos["final_obs"]["self_feat"][..., 4], 1.0)
    # The returned arrays are the caller's: the next step does not overwrite them.
    kept = obs["self_feat"].copy()
    env.step(acts[0])
    assert np.array_equal(kept, obs["self_feat"])


def test_no_autoreset_requires_reset():
    env = acp_gpu.VecEnv(PAPER, num_envs=2, overrides=SMALL, autoreset=False)
    with pytest.raises(ValueError, match="call reset"):
        env.step(np.zeros((2, 6, 2), np.float32))
    env.reset(0)
    for _ in range(8):
        _, _, d, _ = env.step(np.zeros((2, 6, 2), np.float32))
    assert d.all() and env.t == 8
    with pytest.raises(ValueError, match="call reset"):
        env.step(np.zeros((2, 6, 2), np.float32))


@pytest.mark.parametrize(
    "actions, msg",
    [
        (np.zeros((2, 6, 3), np.float32), r"shape \[2, 6, 3\], expected"),
        (np.zeros((2, 6, 2), np.float64), "dtype float64, expected float32"),
        (np.zeros((2, 6, 2), np.int32), "dtype int32, expected float32"),
        ([[[0.0, 0.0]] * 6] * 2, "expected a numpy float32 array"),
    ],
)
def test_bad_actions(actions, msg):
    env = acp_gpu.VecEnv(PAPER, num_envs=2, overrides=SMALL)
    env.reset(0)
    with pytest.raises(ValueError, match=msg):
        env.step(actions)
    assert env.t == 0  # nothing was played


def test_nan_and_non_contiguous_actions():
    env = acp_gpu.VecEnv(PAPER, num_envs=2, overrides=SMALL)
    env.reset(0)
    a = np.zeros((2, 6, 2), np.float32)
    a[1, 3, 0] = np.nan
    with pytest.raises(ValueError, match=r"actions\[1, 3, 0\] = NaN: actions must be finite"):
        env.step(a)
    a[1, 3, 0] = np.inf
    with pytest.raises(ValueError, match="must be finite"):
        env.step(a)
    # A strided view is read element by element; out-of-range values are clamped, not refused.
    big = np.full((2, 6, 4), 5.0, np.float32)[:, :, ::2]
    assert not big.flags.c_contiguous
    e2 = acp_gpu.VecEnv(PAPER, num_envs=2, overrides=SMALL)
    e2.reset(0)
    o1, r1, _, _ = env.step(big)
    o2, r2, _, _ = e2.step(np.ones((2, 6, 2), np.float32))
    assert np.array_equal(r1, r2) and np.array_equal(o1["self_feat"], o2["self_feat"])


@pytest.mark.parametrize(
    "overrides, set_arg",
    [
        ({"env.bogus": 1}, "env.bogus=1"),
        ({"env.num_uavs": "abc"}, "env.num_uavs=abc"),
        ({"env.num_uavs": 0}, "env.num_uavs=0"),
        ({"env.num_pois": 50}, "env.num_pois=50"),
        ({"env.layout": "hexagonal"}, "env.layout=hexagonal"),
    ],
)
def test_config_errors_match_cli(cli, overrides, set_arg):
    with pytest.raises(ValueError) as e:
        acp_gpu.VecEnv(PAPER, num_envs=2, overrides=overrides)
    r = cli("eval", "--config", PAPER, "--policy", "random", "--set", set_arg, "--out", "/nonexistent/x", check=False)
    assert r.returncode == 2
    assert r.stderr.strip() == f"error: {e.value}"


def test_other_errors():
    with pytest.raises(ValueError, match=r"num_envs 0: must be in 1\.\."):
        acp_gpu.VecEnv(num_envs=0)
    with pytest.raises(ValueError, match="unknown backend `tpu`"):
        acp_gpu.VecEnv(num_envs=1, backend="tpu")
    with pytest.raises(ValueError, match="config file `/no/such.toml`"):
        acp_gpu.VecEnv("/no/such.toml", num_envs=1)
    with pytest.raises(ValueError, match="override value"):
        acp_gpu.VecEnv(num_envs=1, overrides={"env.num_uavs": object()})
    with pytest.raises(ValueError, match="num_envs -1: must be in"):
        acp_gpu.VecEnv(num_envs=-1)
    with pytest.raises(ValueError, match="num_envs 16777217: must be in"):
        acp_gpu.VecEnv(num_envs=acp_gpu.MAX_ENVS + 1)


def test_overrides_types_and_layout():
    env = acp_gpu.VecEnv(
        num_envs=2, overrides={"env.layout": "clustered", "env.v_max": 30, "env.penalty": 0.5, **SMALL}
    )
    obs = env.reset(3)
    # Clustered PoIs differ between episodes (drawn from each episode's seed).
    assert not np.array_equal(obs["poi_feat"][0, :, :2], obs["poi_feat"][1, :, :2])


def test_step_releases_the_gil():
    env = acp_gpu.VecEnv(num_envs=256, overrides=SMALL)
    env.reset(0)
    a = np.zeros((256, 6, 2), np.float32)

    def steps():
        for _ in range(8):
            env.step(a)

    inside, seconds = ticks_during(steps)
    # With the GIL held through each step the ticker could only run between steps (at most ~8
    # ticks); released, it ticks throughout.
    assert inside > 8 + 4, (inside, seconds)
