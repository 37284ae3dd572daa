#!/usr/bin/env bash
# The documented RL study of docs/rl_results.md: residual SAC (gated, the default design),
# residual SAC without gate or action penalty (the naive design), and pure SAC, each with
# the same budget on the payload scenario, 3 seeds, two runs at a time on a 2-core machine;
# then every agent and AFxTSMC evaluated on full 30 s episodes of the payload and the
# paper scenarios. Usage: scripts/rl_study.sh [OUT] [TIMESTEPS]
set -euo pipefail
OUT=${1:-runs/rl}
STEPS=${2:-30000}
mkdir -p "$OUT"
jobs=()
for seed in 0 1 2; do
  jobs+=("--mode residual --seed $seed --out $OUT/residual_$seed")
  jobs+=("--mode residual --seed $seed --out $OUT/naive_$seed --set wrapper.gate_error=null --set wrapper.action_penalty=0.0")
  jobs+=("--mode pure --seed $seed --out $OUT/pure_$seed")
done
printf '%s\n' "${jobs[@]}" | xargs -P 2 -I{} sh -c \
  "fara-gym train --algo sac --scenario payload --timesteps $STEPS --no-progress {} > /dev/null 2>&1 && echo done: {}"
agents=()
for d in "$OUT"/residual_* "$OUT"/naive_* "$OUT"/pure_*; do agents+=(--agent "$d"); done
for scenario in payload paper; do
  fara-gym evaluate --scenario "$scenario" --controllers A4 "${agents[@]}" --episodes 1 \
    --out "$OUT/eval_$scenario"
done

