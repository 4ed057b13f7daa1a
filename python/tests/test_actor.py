"""load_actor / NumpyActor against `acp-gpu nn dump` (the Rust forward's outputs on a batch whose
padded slots hold random values and whose agent 0 has every entity masked)."""

import importlib.util

import numpy as np
import pytest

import acp_gpu


@pytest.fixture(params=["transformer", "mlp"])
def dump(cli, tmp_path, request):
    out = tmp_path / request.param
    cli("nn", "dump", "--out", str(out), "--arch", request.param, "--batch", "24", "--seed", "3", "--backend", "cpu")
    batch, _ = acp_gpu.read_safetensors(out / "batch.safetensors")
    outputs, _ = acp_gpu.read_safetensors(out / "outputs.safetensors")
    return out / "model.safetensors", batch, outputs["actor_out"]


def test_numpy_actor_matches_nn_dump(dump):
    model, batch, want = dump
    got = acp_gpu.NumpyActor(model)(batch)
    assert got.shape == want.shape == (24, 2)
    # f32 (Rust) against f64 (NumPy) over ~200 multiply-adds per output: a few f32 ULPs.
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=2e-6)
    # Agent 0 sees no entity: its attention outputs are exactly 0, no NaN.
    assert np.all(np.isfinite(got))


def test_numpy_actor_vecenv_layout(cli, tmp_path):
    out = tmp_path / "d"
    cli("nn", "dump", "--out", str(out), "--backend", "cpu")
    actor = acp_gpu.NumpyActor(out / "model.safetensors")
    env = acp_gpu.VecEnv(num_envs=3)
    obs = env.reset(0)
    a = actor(obs)
    assert a.shape == (3, 6, 2) and np.all(np.abs(a) <= 1)
    flat = {k: v.reshape(-1, *v.shape[2:]) if k != "poi_feat" else v for k, v in obs.items()}
    assert np.array_equal(actor(flat).reshape(3, 6, 2), a)


def test_bad_checkpoint(tmp_path):
    p = tmp_path / "x.safetensors"
    p.write_bytes(b"\x01")
    with pytest.raises(ValueError, match="not a safetensors file"):
        acp_gpu.NumpyActor(p)


@pytest.mark.skipif(importlib.util.find_spec("torch") is None, reason="torch is not installed (optional extra)")
def test_torch_load_actor_matches_nn_dump(dump):
    import torch

    model, batch, want = dump
    m = acp_gpu.load_actor(model)
    assert isinstance(m, torch.nn.Module)
    with torch.no_grad():
        got = m(batch).numpy()
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=2e-6)
