"""load_actor / NumpyActor against `acp-gpu nn dump` (the Rust forward's outputs on a batch whose
padded slots hold random values and whose agent 0 has every entity masked)."""

import json
import struct

import numpy as np
import pytest

import acp_gpu
from conftest import require_module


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


def test_a_flipped_byte_is_refused_and_add_checksum_vouches_for_an_old_file(cli, tmp_path):
    # Issue 39: every reader checks the `data_sha256` of the tensors' data (docs/RELIABILITY.md).
    out = tmp_path / "d"
    cli("nn", "dump", "--out", str(out), "--backend", "cpu")
    model = out / "model.safetensors"
    good = model.read_bytes()
    bad = tmp_path / "bad.safetensors"
    raw = bytearray(good)
    raw[-5] ^= 1
    bad.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match="checksum"):
        acp_gpu.read_safetensors(bad)
    # A file without the key (as an older acp-gpu wrote it) is refused until one vouches for it.
    (n,) = struct.unpack("<Q", good[:8])
    header = json.loads(good[8 : 8 + n])
    del header["__metadata__"]["data_sha256"]
    text = json.dumps(header).encode()
    text += b" " * (-len(text) % 8)
    old = tmp_path / "old.safetensors"
    old.write_bytes(struct.pack("<Q", len(text)) + text + good[8 + n :])
    with pytest.raises(ValueError, match="no `data_sha256`"):
        acp_gpu.read_safetensors(old)
    assert cli("eval", "--backend", "cpu", "--policy", str(old), "--out", str(tmp_path / "e"), check=False).returncode == 2
    acp_gpu.safetensors.add_checksum(old)
    t_old, _ = acp_gpu.read_safetensors(old)
    t, _ = acp_gpu.read_safetensors(model)
    assert t_old.keys() == t.keys() and all(np.array_equal(t_old[k], t[k]) for k in t)
    # The Rust reader takes the vouched-for file too.
    cli("eval", "--backend", "cpu", "--policy", str(old), "--episodes", "1", "--out", str(tmp_path / "e"))


def test_torch_load_actor_matches_nn_dump(dump):
    torch = require_module("torch")

    model, batch, want = dump
    m = acp_gpu.load_actor(model)
    assert isinstance(m, torch.nn.Module)
    with torch.no_grad():
        got = m(batch).numpy()
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=2e-6)
