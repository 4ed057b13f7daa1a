#!/usr/bin/env bash
# Reproduces docs/RESULTS.md: training runs on the paper config, then held-out evaluation of every
# run's best.safetensors and of the baselines on seeds 5000000.., and the results table.
# Usage: bash docs/reproduce-results.sh [SEEDS...]   (default: 0; the paper uses 5 seeds)
# Every run trains for train's default --iterations (384) unless ITERATIONS is set.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release
B=./target/release/acp-gpu
SEEDS=${*:-0}
mkdir -p runs/results
# Plain cloning (the paper's pre-training) is bc_dagger_rounds=0; the default is 10 DAgger rounds
# (the best-evaluated round kept). PPO learns on eq. 8 with its penalty at 0.25 of env.penalty by
# default (train.ppo_penalty_scale); ppo-trans-paper-penalty learns on the paper's reward.
# DDPG and TD3 default to TD3+BC (alpha 1) and learn on the penalty at 0.25 (train.
# offpolicy_penalty_scale) since 2026-12-17; PL gives them the paper's objective and reward, as
# RESULTS.md's older rows ran; ddpg-trans-default is today's default.
P0="--set train.bc_dagger_rounds=0"
PL="--set train.td3bc_alpha=0 --set train.offpolicy_penalty_scale=1"
variants=(
  "ppo-trans-default:"
  "ppo-trans-paper-penalty:--set train.ppo_penalty_scale=1"
  "ddpg-trans-default:--algo ddpg"
  "ddpg-trans:--algo ddpg --arch transformer --pretrain on $P0 $PL"
  "ddpg-trans-nopre:--algo ddpg --arch transformer --pretrain off $P0 $PL"
  "ddpg-mlp:--algo ddpg --arch mlp --pretrain on $P0 $PL"
  "trpo-trans:--algo trpo --arch transformer --pretrain on $P0"
  "ddpg-trans-td3bc-u32:--algo ddpg --set train.td3bc_alpha=2.5 --set train.updates_per_iter=32 --set train.offpolicy_penalty_scale=1"
  "ddpg-trans-dagger4:--algo ddpg --arch transformer --pretrain on --set train.bc_dagger_rounds=4 $PL"
  "trpo-trans-dagger4:--algo trpo --arch transformer --pretrain on --set train.bc_dagger_rounds=4"
  "ddpg-trans-dagger4-anchor4:--algo ddpg --arch transformer --pretrain on --set train.bc_dagger_rounds=4 --set train.anchor_weight=4 $PL"
  "ddpg-mlp-dagger4-anchor4:--algo ddpg --arch mlp --pretrain on --set train.bc_dagger_rounds=4 --set train.anchor_weight=4 $PL"
)
# VARIANTS=name1,name2 restricts the training runs to those variants (default: all).
if [ -n "${VARIANTS:-}" ]; then
  keep=()
  for v in "${variants[@]}"; do [[ ",$VARIANTS," == *",${v%%:*},"* ]] && keep+=("$v"); done
  variants=("${keep[@]}")
fi
for seed in $SEEDS; do
  for v in "${variants[@]}"; do
    name=${v%%:*}; flags=${v#*:}
    out=runs/results/$name-s$seed
    [ -f "$out/summary.txt" ] && continue
    if [ -d "$out/checkpoints" ]; then resume=(--resume "$out"); else resume=(--out "$out"); fi
    # shellcheck disable=SC2086
    $B train --envs 512 --iterations "${ITERATIONS:-384}" $flags --seed "$seed" "${resume[@]}" > "$out.summary.tmp" 2>&1
    mv "$out.summary.tmp" "$out/summary.txt"
  done
done
for p in acs-first f-first random astar; do
  o=runs/results/baseline-$p-heldout
  [ -f $o/metrics.json ] || $B eval --config configs/paper.toml --policy $p --episodes 16 --seed 5000000 --no-trajectory --out $o > /dev/null
done
for d in runs/results/*-s[0-9]*; do
  [ -f "$d/summary.txt" ] && [ -f "$d/best.safetensors" ] || continue
  [ -f "$d/heldout/metrics.json" ] || $B eval --config configs/paper.toml --policy "$d/best.safetensors" --episodes 16 --seed 5000000 --no-trajectory --out "$d/heldout" > /dev/null
  # The actor as training left it (the newest checkpoint), next to the best-evaluated one.
  last=$(ls "$d"/checkpoints/iter-*.safetensors 2>/dev/null | tail -1)
  [ -n "$last" ] && { [ -f "$d/heldout-final/metrics.json" ] || $B eval --config configs/paper.toml --policy "$last" --episodes 16 --seed 5000000 --no-trajectory --out "$d/heldout-final" > /dev/null; }
done
python3 docs/results-table.py
