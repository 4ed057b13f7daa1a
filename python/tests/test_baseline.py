"""Baselines from Python give the CLI's episodes: same seed -> the same ACS, fairness, return."""

import numpy as np
import pytest

import acp_gpu
from conftest import PAPER, require_gpu_or_skip


def play(env, policy, seed, safety=None):
    env.reset(seed)
    pol = acp_gpu.Baseline(policy, env, safety=safety)
    for _ in range(env.slots):
        _, _, dones, infos = env.step(pol())
    assert dones.all()
    return infos


@pytest.mark.parametrize(
    "policy, sets",
    [
        ("acs-first", ()),
        ("acs-first", ("env.num_uavs=8", "env.layout=uniform")),
        ("f-first", ()),
        ("random", ("env.layout=clustered",)),
    ],
)
def test_python_episode_equals_cli_eval(eval_metrics, policy, sets):
    episodes, seed = 3, 40
    m = eval_metrics(policy, episodes, seed, sets)
    overrides = dict(s.split("=", 1) for s in sets)
    overrides = {k: int(v) if v.isdigit() else v for k, v in overrides.items()}
    env = acp_gpu.VecEnv(PAPER, num_envs=episodes, overrides=overrides)
    infos = play(env, policy, seed)
    for e, ep in enumerate(m["episodes"]):
        assert ep["seed"] == infos["seed"][e]
        # Bit-identical: the same f32 arithmetic; JSON holds the f32's shortest repr.
        assert np.float32(ep["acs"]) == infos["acs"][e]
        assert np.float32(ep["fairness"]) == infos["fairness"][e]
        assert np.float32(ep["return"]) == infos["return"][e]
        assert ep["failed"] == bool(infos["failed"][e])
        assert np.array_equal(np.float32(ep["energy_used_j"]), infos["energy_used_j"][e])


@pytest.mark.parametrize("policy", ["acs-first", "f-first"])
def test_the_safety_layer_from_python_equals_cli_eval(eval_metrics, policy):
    episodes, seed = 3, 40
    m = eval_metrics(policy, episodes, seed, extra=("--safety", "on"))
    assert m["safety"]["margin_slots"] == 1.0
    env = acp_gpu.VecEnv(PAPER, num_envs=episodes)
    infos = play(env, policy, seed, safety=True)
    bare = play(acp_gpu.VecEnv(PAPER, num_envs=episodes), policy, seed)
    for e, ep in enumerate(m["episodes"]):
        assert np.float32(ep["acs"]) == infos["acs"][e]
        assert np.float32(ep["return"]) == infos["return"][e]
        assert not ep["failed"] and not infos["failed"][e]
    # Without it the heuristics lose links on the paper's scenario (the layer did something).
    assert bare["failed"].any()


def test_baseline_resets_with_the_env_and_rejects_bad_names():
    env = acp_gpu.VecEnv(PAPER, num_envs=2, overrides={"env.slots": 8})
    with pytest.raises(ValueError, match="unknown policy `greedy`"):
        acp_gpu.Baseline("greedy", env)
    pol = acp_gpu.Baseline("random", env)
    with pytest.raises(ValueError, match="call env.reset"):
        pol()
    env.reset(1)
    first = pol()
    assert first.shape == (2, 6, 2) and first.dtype == np.float32
    assert np.all(np.abs(first) <= 1)
    env.step(first)
    env.reset(1)
    # A new episode from the same seeds: the policy's streams restart too.
    assert np.array_equal(pol(), first)


def test_gpu_backend_matches_cpu():
    require_gpu_or_skip()
    cpu = play(acp_gpu.VecEnv(PAPER, num_envs=2, backend="cpu", overrides={"env.slots": 32}), "acs-first", 7)
    gpu_env = acp_gpu.VecEnv(PAPER, num_envs=2, backend="gpu", overrides={"env.slots": 32})
    assert gpu_env.backend == "gpu"
    gpu = play(gpu_env, "acs-first", 7)
    # The shaders' f32 transcendentals may differ by a few ULPs from the CPU's (docs/GPU.md).
    for k in ("acs", "fairness"):
        assert np.allclose(cpu[k], gpu[k], rtol=1e-4, atol=1e-5), k
