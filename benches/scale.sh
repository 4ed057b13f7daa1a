#!/usr/bin/env bash
# benches/scale.sh — scale in cost (docs/PERF.md, "Scale in cost"): one PPO iteration of the default
# recipe (`bench train`, 16 rollout slots, then the update) on the CPU path for each of
# envs in {512, 4096} x N = num_uavs in {6, 12, 24} x K = num_pois in {100, 400}, grid layout.
# One JSON line per point on stdout (bench train's own, plus "wall_s" of the whole command); a
# point refused by the memory budget or failing prints {"bench":"failed",...} and the loop goes
# on. Run it on a quiet machine: the figures are wall times. Usage, from anywhere:
#   bash benches/scale.sh > scale.jsonl
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet
B=./target/release/acp-gpu
for envs in 512 4096; do
  for n in 6 12 24; do
    for k in 100 400; do
      t0=$(date +%s.%N)
      code=0
      line=$(timeout "${ACP_BENCH_TIMEOUT:-300}" "$B" bench train --backend cpu --envs "$envs" --steps 16 \
        --set "env.num_uavs=$n" --set "env.num_pois=$k" --json 2>/dev/null | tail -1) || code=$?
      t1=$(date +%s.%N)
      if [ "$code" -ne 0 ] || [ -z "$line" ]; then
        echo "{\"bench\":\"failed\",\"envs\":$envs,\"uavs\":$n,\"pois\":$k,\"exit\":$code}"
      else
        echo "${line%\}},\"wall_s\":$(python3 -c "print(round($t1 - $t0, 2))")}"
      fi
    done
  done
done
