"""``acp_gpu.train``: the Rust trainer from Python is the run ``acp-gpu train`` makes (same
log.jsonl, byte-identical best.safetensors), the progress callback sees every log line, bad
arguments raise ValueError, and the result's policy flies a VecEnv."""

import json

import numpy as np
import pytest

import acp_gpu
from conftest import ROOT, require_gpu_or_skip, ticks_during

SMALL = str(ROOT / "configs" / "ci-small.toml")
# The fast settings of the Rust tests (tests/common/cli.rs, FAST), 4 envs, 4 iterations.
FAST = {
    "train.bc_max_epochs": 2,
    "train.bc_dagger_rounds": 4,
    "train.warmup_slots": 64,
    "train.eval_every": 2,
    "train.eval_episodes": 2,
    "train.batch_slots": 16,
    "train.updates_per_iter": 2,
    "train.actor_delay_iters": 1,
    "train.replay_bytes": 4000000,
}
ENVS, ITERS = 4, 4


def fast_train(out, **kw):
    args = dict(config=SMALL, overrides=FAST, out=out, envs=ENVS, iterations=ITERS)
    args.update(kw)
    return acp_gpu.train(**args)


def log_lines(path):
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def untimed(lines):
    return [{k: v for k, v in d.items() if not k.startswith("time/")} for d in lines]


def files_of(d):
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One Python training with a progress callback: (result, the lines it was called with)."""
    out = tmp_path_factory.mktemp("train") / "py"
    seen = []
    result = fast_train(out, progress=seen.append)
    return result, seen


def cli_train(cli, out, backend="cpu", overrides=FAST):
    args = ["train", "--config", SMALL, "--envs", str(ENVS), "--iterations", str(ITERS)]
    args += ["--seed", "0", "--out", str(out), "--backend", backend, "--algo", "ppo"]
    for k, v in overrides.items():
        args += ["--set", f"{k}={str(v).lower() if isinstance(v, bool) else v}"]
    cli(*args)


def assert_same_run(py_dir, cli_dir):
    py_log = log_lines(py_dir / "log.jsonl")
    assert py_log, "the Python run wrote no log lines"
    assert untimed(py_log) == untimed(log_lines(cli_dir / "log.jsonl"))
    assert (py_dir / "best.safetensors").read_bytes() == (cli_dir / "best.safetensors").read_bytes()


def test_same_run_as_the_cli(run, cli, tmp_path):
    result, _ = run
    cli_train(cli, tmp_path / "cli")
    assert_same_run(result.run_dir, tmp_path / "cli")


def test_same_run_as_the_cli_on_the_gpu(cli, tmp_path):
    require_gpu_or_skip()
    # The safety layer runs on the host, so device rollouts train without it.
    overrides = {**FAST, "train.safety": False}
    result = fast_train(tmp_path / "py", backend="gpu", overrides=overrides)
    cli_train(cli, tmp_path / "cli", backend="gpu", overrides=overrides)
    assert_same_run(result.run_dir, tmp_path / "cli")


def test_result(run):
    result, _ = run
    assert result.best_path == result.run_dir / "best.safetensors"
    assert result.best_path.is_file()
    assert result.iterations == ITERS and result.iterations_done == ITERS
    assert result.trained.policy == "trained"
    assert result.baselines, "no baseline rows in the closing table"
    for row in result.rows:
        assert row.episodes == len(row.per_episode["acs"]) > 0
        assert 0.0 <= row.acs <= 1.0 and 0.0 <= row.fairness <= 1.0
        assert 0.0 <= row.failed <= 1.0
        assert np.isfinite(row.ret)
        assert row.policy in result.table
    assert result.table.startswith("policy")


def test_progress_gets_every_line_in_order(run):
    result, seen = run
    assert seen == log_lines(result.run_dir / "log.jsonl")
    assert all(isinstance(d, dict) for d in seen)


def test_bad_override_raises_value_error(tmp_path):
    with pytest.raises(ValueError, match="train.no_such_key"):
        fast_train(tmp_path / "a", overrides={**FAST, "train.no_such_key": 1})
    with pytest.raises(ValueError, match="train.bc_max_epochs"):
        fast_train(tmp_path / "b", overrides={**FAST, "train.bc_max_epochs": "many"})
    with pytest.raises(ValueError, match="--algo"):
        fast_train(tmp_path / "c", algo="nope")
    with pytest.raises(ValueError, match="envs"):
        fast_train(tmp_path / "d", envs=0)
    with pytest.raises(ValueError, match="iterations"):
        fast_train(tmp_path / "e", iterations=0)


def test_existing_run_directory_is_refused_and_kept(run):
    result, _ = run
    before = files_of(result.run_dir)
    seen = []
    with pytest.raises(ValueError, match="already holds a training run"):
        fast_train(result.run_dir, progress=seen.append)
    assert seen == []
    assert files_of(result.run_dir) == before


def test_progress_error_is_raised_after_the_run(tmp_path):
    calls = []

    def progress(line):
        calls.append(line)
        raise KeyError("from the callback")

    with pytest.raises(KeyError, match="from the callback"):
        fast_train(tmp_path / "run", iterations=2, progress=progress)
    assert len(calls) == 1
    assert (tmp_path / "run" / "best.safetensors").is_file()


def test_training_releases_the_gil(tmp_path):
    inside, seconds = ticks_during(lambda: fast_train(tmp_path / "run", iterations=2), 0.001)
    # Holding the GIL, the native call would leave the ticker no slot at all.
    assert inside >= 10, f"{inside} ticks in {seconds:.2f} s of training"


def test_policy_flies_a_vecenv_episode(run):
    result, _ = run
    env = acp_gpu.VecEnv(config=SMALL, num_envs=2, backend="cpu")
    policy = result.policy(env)
    env.reset(seed=5)
    for t in range(env.slots):
        actions = policy()
        assert actions.shape == (2, env.num_uavs, 2) and actions.dtype == np.float32
        _, rewards, dones, infos = env.step(actions)
        assert np.isfinite(rewards).all()
    assert dones.all()
    assert infos["acs"].shape == (2,)
    assert ((infos["acs"] >= 0) & (infos["acs"] <= 1)).all()
