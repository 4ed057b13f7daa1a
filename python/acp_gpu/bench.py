"""``python -m acp_gpu.bench``: env-steps/s through Python (``VecEnv.step``: actions in, the
observation dict, rewards, dones and infos out as NumPy arrays), beside ``acp-gpu bench env``'s
figure for the same config and batch when the CLI binary is found, in the same run.

Both time step + observe of every env with uniform random actions, 16 action slots cycled,
after 8 warm-up slots (as ``src/bench.rs``)."""

import argparse
import json
import os
import shutil
import subprocess
import time

import numpy as np

from ._native import VecEnv


def bench_python(config, envs, steps, backend, overrides):
    env = VecEnv(config=config, num_envs=envs, backend=backend, overrides=overrides)
    env.reset(0)
    rng = np.random.default_rng(7)
    acts = rng.uniform(-1, 1, (16, envs, env.num_uavs, 2)).astype(np.float32)
    for s in range(min(8, steps)):
        env.step(acts[s % 16])
    t0 = time.perf_counter()
    for s in range(steps):
        env.step(acts[s % 16])
    secs = max(time.perf_counter() - t0, 1e-9)
    return {
        "bench": "env_python",
        "backend": env.backend,
        "envs": envs,
        "uavs": env.num_uavs,
        "pois": env.num_pois,
        "steps": steps,
        "seconds": secs,
        "env_steps_per_s": envs * steps / secs,
    }


def bench_cli(binary, config, envs, steps, backend, sets):
    args = [binary, "bench", "env", "--backend", backend, "--envs", str(envs), "--steps", str(steps), "--json"]
    if config:
        args += ["--config", config]
    for s in sets:
        args += ["--set", s]
    out = subprocess.run(args, capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m acp_gpu.bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default=None)
    ap.add_argument("--envs", type=int, default=512)
    ap.add_argument("--steps", type=int, default=256)
    ap.add_argument("--backend", default="cpu")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--repeats", type=int, default=3, help="alternating Python / CLI measurements; the best of each is reported")
    ap.add_argument("--cli", default=os.environ.get("ACP_GPU_BIN") or shutil.which("acp-gpu"), help="the acp-gpu binary (default: ACP_GPU_BIN or PATH)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    overrides = dict(s.split("=", 1) for s in a.sets)
    py, cli = [], []
    for _ in range(max(a.repeats, 1)):
        py.append(bench_python(a.config, a.envs, a.steps, a.backend, overrides))
        if a.cli:
            cli.append(bench_cli(a.cli, a.config, a.envs, a.steps, a.backend, a.sets))
    best_py = max(py, key=lambda r: r["env_steps_per_s"])
    lines = [best_py]
    if cli:
        best_cli = max(cli, key=lambda r: r["env_steps_per_s"])
        lines.append(best_cli)
        lines.append(
            {
                "bench": "env_python_vs_cli",
                "envs": a.envs,
                "python_env_steps_per_s": best_py["env_steps_per_s"],
                "cli_env_steps_per_s": best_cli["env_steps_per_s"],
                "cli_over_python": best_cli["env_steps_per_s"] / best_py["env_steps_per_s"],
            }
        )
    for r in lines:
        if a.json:
            print(json.dumps(r))
        elif r["bench"] == "env_python":
            print(f"python VecEnv ({r['backend']}): {r['envs']} envs: {r['env_steps_per_s']:.0f} env-steps/s")
        elif r["bench"] == "env":
            print(f"acp-gpu bench env ({r['backend']}): {r['envs']} envs: {r['env_steps_per_s']:.0f} env-steps/s")
        else:
            print(f"CLI / Python = {r['cli_over_python']:.3f}")
    if not cli:
        print("(no acp-gpu binary found: pass --cli PATH or set ACP_GPU_BIN to compare with the CLI)")


if __name__ == "__main__":
    main()
