"""load_actor's torch module against the Rust actor on the observations of a real episode:
a shipped checkpoint drives a VecEnv (the Rust actor, through ``Baseline(path, env,
safety=False)``: the deterministic mean action the CLI's ``eval`` computes), and at every slot
the torch module gets the same observation. A short communication range leaves neighbours and
PoIs masked. Skipped, with the reason, without torch (.ci/test-torch.sh runs it).

The tolerance is 2e-5, not 1e-5: both forwards are float32 with different summation orders,
each about 1e-5 from the exact (float64) forward on this checkpoint, so they differ by up to
1.4e-5 measured here (docs/PYTHON.md, "Torch, TorchRL, BenchMARL")."""

import pathlib

import numpy as np

import acp_gpu
from conftest import ROOT, require_module

CKPT = ROOT / "docs" / "checkpoints" / "ppo-trans-default-s1.safetensors"


def test_load_actor_agrees_with_the_rust_actor_step_by_step():
    torch = require_module("torch")
    assert pathlib.Path(CKPT).exists(), CKPT
    module = acp_gpu.load_actor(CKPT)
    env = acp_gpu.VecEnv(num_envs=4, overrides={"env.comm_range_m": 300.0, "env.slots": 48}, autoreset=False)
    rust = acp_gpu.Baseline(str(CKPT), env, safety=False)
    obs = env.reset(11)
    seen = {"nbr_absent": 0, "nbr_present": 0, "poi_absent": 0, "poi_present": 0}
    worst = worst64 = 0.0
    exact = acp_gpu.load_actor(CKPT).double()
    for t in range(env.slots):
        want = rust()
        with torch.no_grad():
            got = module({k: torch.from_numpy(v) for k, v in obs.items()}).numpy()
        assert got.shape == want.shape == (4, env.num_uavs, 2)
        with torch.no_grad():
            got64 = exact({k: torch.from_numpy(v).double() for k, v in obs.items()}).numpy()
        worst = max(worst, float(np.max(np.abs(got - want))))
        worst64 = max(worst64, float(np.max(np.abs(got64 - want))))
        np.testing.assert_allclose(got, want, rtol=0, atol=2e-5, err_msg=f"slot {t}")
        np.testing.assert_allclose(got64, want, rtol=0, atol=2e-5, err_msg=f"slot {t} (float64)")
        for key, name in (("nbr_mask", "nbr"), ("poi_mask", "poi")):
            m = obs[key]
            seen[name + "_absent"] += int((m == 0).sum())
            seen[name + "_present"] += int((m == 1).sum())
        obs, _, dones, _ = env.step(want)  # the closed loop of the Rust actor
    assert dones.all()
    # The episode exercised both sides of every mask.
    assert all(v > 0 for v in seen.values()), seen
    print(f"max |torch - rust| {worst:.2e} (float32 module), {worst64:.2e} (float64 module)")
    assert 0 < worst <= 2e-5
