#!/usr/bin/env bash
# The documented RL study of docs/rl_results.md: SAC, 30k agent steps at 100 Hz per run
# (the same budget for every design), 3 seeds each, two runs at a time on a 2-core machine.
# Residual designs (agents/hyperparams/sac.yml holds the default, "mixed"):
#   mixed     residual hidden from AFxTSMC's observer + gate at 1e-3 rad + log-error reward
#             + action penalty, residual scale 10 N·m, trained on paper+payload (2 envs)
#             <- the default
#   long      the default with twice the budget (60k steps; --timesteps given last wins)
#   mixed20   the same with a residual scale of 20 N·m
#   penalty   the default with a 10x larger action penalty (0.1)
#   accel     the default with the residual in acceleration space (Ŵ(q)·5 rad/s²·a)
#   hidden    the same without the gate, trained on payload only
#   gated     residual seen by the observer, gate at 1e-3 rad, action penalty, payload only
#   logreward gated + the log-error reward, payload only
#   naive     residual seen by the observer, no gate, no penalty, payload only
#   pure      pure SAC (the agent outputs the whole torque), payload only
# then AFxTSMC and every agent on a full 30 s episode of the payload and the paper setups,
# and the summary over seeds. Usage: scripts/rl_study.sh [OUT] [TIMESTEPS]
set -euo pipefail
OUT=${1:-runs/rl}
STEPS=${2:-30000}
mkdir -p "$OUT"
SEEN="--set wrapper.hide_residual=false --set wrapper.log_error_weight=0.0"
jobs=()
for seed in 0 1 2; do
  jobs+=("--mode residual --seed $seed --out $OUT/mixed_$seed --scenario paper+payload --set n_envs=2")
  jobs+=("--mode residual --seed $seed --out $OUT/long_$seed --scenario paper+payload --set n_envs=2 --timesteps 60000")
  jobs+=("--mode residual --seed $seed --out $OUT/mixed20_$seed --scenario paper+payload --set n_envs=2 --set wrapper.scale=20.0")
  jobs+=("--mode residual --seed $seed --out $OUT/penalty_$seed --scenario paper+payload --set n_envs=2 --set wrapper.action_penalty=0.1")
  jobs+=("--mode residual --seed $seed --out $OUT/accel_$seed --scenario paper+payload --set n_envs=2 --set wrapper.residual_space=acceleration --set wrapper.scale=5.0")
  jobs+=("--mode residual --seed $seed --out $OUT/hidden_$seed --set wrapper.gate_error=null --set wrapper.scale=20.0")
  jobs+=("--mode residual --seed $seed --out $OUT/gated_$seed $SEEN --set wrapper.scale=20.0")
  jobs+=("--mode residual --seed $seed --out $OUT/logreward_$seed $SEEN --set wrapper.log_error_weight=0.1 --set wrapper.scale=20.0")
  jobs+=("--mode residual --seed $seed --out $OUT/naive_$seed $SEEN --set wrapper.gate_error=null --set wrapper.action_penalty=0.0 --set wrapper.scale=20.0")
  jobs+=("--mode pure --seed $seed --out $OUT/pure_$seed")
done
# --scenario given last wins: the default is payload, mixed overrides it.
printf '%s\n' "${jobs[@]}" | xargs -P 2 -I{} sh -c \
  "fara-gym train --algo sac --scenario payload --timesteps $STEPS --no-progress {} > /dev/null 2>&1 && echo done: {}"
agents=()
for design in mixed long mixed20 penalty accel hidden gated logreward naive pure; do
  for d in "$OUT"/${design}_*; do agents+=(--agent "$d"); done
done
for scenario in payload paper; do
  fara-gym evaluate --scenario "$scenario" --controllers A4 "${agents[@]}" --episodes 1 \
    --out "$OUT/eval_$scenario"
done
python "$(dirname "$0")/rl_summary.py" "$OUT"
