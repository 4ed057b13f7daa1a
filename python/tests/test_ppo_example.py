"""examples/ppo.py runs end to end on a tiny config (CleanRL's habit: every script in CI with
tiny sizes). Needs torch, an optional extra: skipped, with the reason, where it is absent."""

import pathlib
import runpy
import sys

from conftest import require_module


def test_ppo_tiny(capsys, monkeypatch):
    require_module("torch")
    script = pathlib.Path(__file__).resolve().parents[1] / "examples" / "ppo.py"
    monkeypatch.setattr(sys, "argv", [str(script), "--num-envs", "4", "--num-steps", "8", "--iterations", "2", "--set", "env.slots=16"])
    runpy.run_path(str(script), run_name="__main__")
    out = capsys.readouterr().out
    assert "iter 2/2" in out and "final mean ACS" in out and "nan" not in out.split("final mean ACS")[1]
