"""Shared fixtures: the repository root and the `acp-gpu` CLI binary the equivalence tests
compare against (ACP_GPU_BIN, else target/release/acp-gpu; `bash .ci/test.sh` builds it first).
Without the binary those tests skip with the reason, unless ACP_REQUIRE_CLI=1 (CI), where they
fail."""

import json
import os
import pathlib
import subprocess
import threading
import time

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
PAPER = str(ROOT / "configs" / "paper.toml")


def _skip_or_fail(reason):
    if os.environ.get("ACP_REQUIRE_CLI") == "1":
        pytest.fail(f"ACP_REQUIRE_CLI=1 but {reason}")
    pytest.skip(reason)


@pytest.fixture(scope="session")
def cli():
    path = pathlib.Path(os.environ.get("ACP_GPU_BIN", ROOT / "target" / "release" / "acp-gpu"))
    if not path.exists():
        _skip_or_fail(f"no acp-gpu binary at {path} (cargo build --release, or set ACP_GPU_BIN)")

    def run(*args, check=True):
        r = subprocess.run([str(path), *args], capture_output=True, text=True)
        if check and r.returncode != 0:
            raise AssertionError(f"acp-gpu {' '.join(args)} failed: {r.stderr}")
        return r

    return run


@pytest.fixture
def eval_metrics(cli, tmp_path):
    """`acp-gpu eval` on the CPU backend; returns its metrics.json."""

    def run(policy, episodes, seed, sets=(), extra=()):
        out = tmp_path / f"eval-{policy}-{seed}-{len(extra)}"
        args = ["eval", "--config", PAPER, "--policy", policy, "--episodes", str(episodes)]
        args += ["--seed", str(seed), "--out", str(out), "--no-trajectory", "--backend", "cpu"]
        args += list(extra)
        for s in sets:
            args += ["--set", s]
        cli(*args)
        return json.loads((out / "metrics.json").read_text())

    return run


def require_gpu_or_skip():
    """`backend="gpu"` tests: skip where no adapter opens, unless ACP_REQUIRE_GPU=1 (CI)."""
    import acp_gpu

    try:
        return acp_gpu.VecEnv(num_envs=1, backend="gpu")
    except RuntimeError as e:
        if os.environ.get("ACP_REQUIRE_GPU") == "1":
            pytest.fail(f"ACP_REQUIRE_GPU=1 but no GPU adapter: {e}")
        pytest.skip(f"no GPU adapter: {e}")


def ticks_during(call, period=0.0005):
    """Runs ``call()`` while a Python thread ticks every ``period`` s; returns (ticks during the
    call, its seconds). A native call holding the GIL leaves the ticker no slot."""
    ticks, stop = [], threading.Event()

    def ticker():
        while not stop.is_set():
            ticks.append(time.perf_counter())
            time.sleep(period)

    th = threading.Thread(target=ticker)
    th.start()
    try:
        t0 = time.perf_counter()
        call()
        t1 = time.perf_counter()
    finally:
        stop.set()
        th.join()
    return sum(t0 < t < t1 for t in ticks), t1 - t0


def require_module(name):
    """An optional package (torch, torchrl, benchmarl) for the tests that need it: imported, or
    the test skips with the reason; with ACP_REQUIRE_TORCH=1 (.ci/test-torch.sh) it fails."""
    import importlib

    try:
        return importlib.import_module(name)
    except ImportError as e:
        if os.environ.get("ACP_REQUIRE_TORCH") == "1":
            pytest.fail(f"ACP_REQUIRE_TORCH=1 but {name} does not import: {e}")
        pytest.skip(f"{name} is not installed (optional; .ci/test-torch.sh installs it and runs this test)")
