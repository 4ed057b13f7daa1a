#!/usr/bin/env bash
# benches/env_ratio.sh — the env shaders' measure: the GPU path's env step against the CPU
# path's in the same run, as docs/PERF.md quotes it. Alternates `bench env --backend cpu` and
# `--backend gpu` (paper config) ROUNDS times, prints each round's ratio and the medians, so a
# drift in the machine's speed between rounds moves both sides of a pair alike. On a machine
# without a hardware GPU `--backend gpu` is lavapipe, on the same cores as the CPU path: the
# ratio then measures the shaders' work per env, not hardware.
# Usage, from anywhere:
#   bash benches/env_ratio.sh [ROUNDS=5] [ENVS=4096] [STEPS=64]
# Other BIN=path compares another build's GPU path against this build's CPU path (e.g. the
# binary before a shader change, for before/after ratios in the same rounds).
set -euo pipefail
cd "$(dirname "$0")/.."
rounds=${1:-5}
envs=${2:-4096}
steps=${3:-64}
cargo build --release --quiet
B=./target/release/acp-gpu
OTHER=${BIN:-}
bench() {
  "$1" bench env --backend "$2" --config configs/paper.toml --envs "$envs" --steps "$steps" \
    --json 2>/dev/null | head -n 1
}
{
  for _ in $(seq "$rounds"); do
    echo "cpu $(bench "$B" cpu)"
    echo "gpu $(bench "$B" gpu)"
    if [ -n "$OTHER" ]; then echo "other $(bench "$OTHER" gpu)"; fi
  done
} | python3 -c '
import json, statistics, sys
runs = {}
for line in sys.stdin:
    side, _, js = line.partition(" ")
    runs.setdefault(side, []).append(json.loads(js)["env_steps_per_s"])
cpu = runs.pop("cpu")
out = {"bench": "env_ratio", "envs": int(sys.argv[1]), "rounds": len(cpu),
       "cpu_env_steps_per_s_median": statistics.median(cpu)}
for side, v in runs.items():
    r = [g / c for g, c in zip(v, cpu)]
    out[side + "_env_steps_per_s_median"] = statistics.median(v)
    out[side + "_over_cpu"] = [round(x, 3) for x in r]
    out[side + "_over_cpu_median"] = round(statistics.median(r), 3)
print(json.dumps(out))
' "$envs"
