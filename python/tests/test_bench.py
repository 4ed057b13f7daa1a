"""python -m acp_gpu.bench runs and, given the CLI, prints both figures and their ratio."""

import json
import subprocess
import sys


def test_bench_prints_both_figures(cli):
    import os

    binary = os.environ.get("ACP_GPU_BIN") or str(__import__("conftest").ROOT / "target" / "release" / "acp-gpu")
    r = subprocess.run(
        [sys.executable, "-m", "acp_gpu.bench", "--envs", "8", "--steps", "4", "--repeats", "1", "--json", "--cli", binary],
        capture_output=True, text=True, check=True, cwd="/",
    )
    lines = [json.loads(l) for l in r.stdout.splitlines()]
    assert [l["bench"] for l in lines] == ["env_python", "env", "env_python_vs_cli"]
    assert lines[0]["env_steps_per_s"] > 0 and lines[2]["cli_over_python"] > 0
