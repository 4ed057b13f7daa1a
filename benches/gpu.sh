#!/usr/bin/env bash
# benches/gpu.sh — the hardware benchmark of docs/PERF.md ("Hardware GPU: waiting for figures").
# One JSON line per measurement on stdout, device and CPU path back to back in the same run:
#   env step at 512 / 4 096 / 65 536 / 262 144 envs (paper config, with observations; per-kernel
#   times in "stages"), the network passes (bench nn), and the train loop (bench train, PPO and
#   DDPG) on both backends. A measurement that fails (e.g. a batch over the device's limits)
#   prints {"bench":"failed","command":...,"exit":...} and the script goes on.
# Budget: under 5 minutes after the build on a machine with a hardware GPU (each command is
# bounded by `timeout`); `--backend gpu` takes the best hardware adapter (`acp-gpu info`, on
# stderr, names it). Usage, from anywhere:
#   bash benches/gpu.sh > gpu-bench.jsonl
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet
B=./target/release/acp-gpu
"$B" info >&2
run() {
  local code=0
  timeout "${ACP_BENCH_TIMEOUT:-60}" "$B" "$@" --json || code=$?
  if [ "$code" -ne 0 ]; then
    printf '{"bench":"failed","command":"%s","exit":%d}\n' "$*" "$code"
  fi
}
start=$(date +%s)
for es in 512:256 4096:64 65536:16 262144:8; do
  E=${es%%:*}
  S=${es##*:}
  run bench env --backend gpu --config configs/paper.toml --envs "$E" --steps "$S"
  run bench env --backend cpu --config configs/paper.toml --envs "$E" --steps "$S"
done
for E in 512 4096; do
  run bench nn --backend gpu --config configs/paper.toml --envs "$E"
  run bench nn --backend cpu --config configs/paper.toml --envs "$E"
done
for algo in ppo ddpg; do
  # (the safety layer corrects actions on the host: off on both sides, so they compare)
  run bench train --backend gpu --config configs/paper.toml --envs 512 --steps 64 --algo "$algo" --set train.safety=false
  run bench train --backend cpu --config configs/paper.toml --envs 512 --steps 64 --algo "$algo" --set train.safety=false
done
echo "benches/gpu.sh: $(($(date +%s) - start)) s of measurements" >&2
