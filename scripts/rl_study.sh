#!/usr/bin/env bash
# The documented RL study of docs/rl_results.md. On the payload scenario, 3 seeds each,
# the same budget (30k agent steps at 100 Hz), two runs at a time on a 2-core machine:
#   hidden    the default residual design: the residual is hidden from AFxTSMC's observer,
#             log-error reward term, small action penalty (agents/hyperparams/sac.yml)
#   gated     residual seen by the observer, gated by min(1, |e|/1e-3), action penalty
#   logreward gated + the log-error reward term
#   naive     residual seen by the observer, no gate, no penalty, quadratic reward only
#   pure      pure SAC (the agent outputs the whole torque)
# then every agent and AFxTSMC on a full 30 s episode of the payload and the paper setups.
# Usage: scripts/rl_study.sh [OUT] [TIMESTEPS]
set -euo pipefail
OUT=${1:-runs/rl}
STEPS=${2:-30000}
mkdir -p "$OUT"
SEEN="--set wrapper.hide_residual=false --set wrapper.log_error_weight=0.0"
jobs=()
for seed in 0 1 2; do
  jobs+=("--mode residual --seed $seed --out $OUT/hidden_$seed")
  jobs+=("--mode residual --seed $seed --out $OUT/gated_$seed $SEEN --set wrapper.gate_error=0.001")
  jobs+=("--mode residual --seed $seed --out $OUT/logreward_$seed $SEEN --set wrapper.gate_error=0.001 --set wrapper.log_error_weight=0.1")
  jobs+=("--mode residual --seed $seed --out $OUT/naive_$seed $SEEN --set wrapper.action_penalty=0.0")
  jobs+=("--mode pure --seed $seed --out $OUT/pure_$seed")
done
printf '%s\n' "${jobs[@]}" | xargs -P 2 -I{} sh -c \
  "fara-gym train --algo sac --scenario payload --timesteps $STEPS --no-progress {} > /dev/null 2>&1 && echo done: {}"
agents=()
for design in hidden gated logreward naive pure; do
  for d in "$OUT"/${design}_*; do agents+=(--agent "$d"); done
done
for scenario in payload paper; do
  fara-gym evaluate --scenario "$scenario" --controllers A4 "${agents[@]}" --episodes 1 \
    --out "$OUT/eval_$scenario"
done
