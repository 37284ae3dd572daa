#!/usr/bin/env bash
# The documented RL study of docs/rl_results.md: SAC at 100 Hz, two runs at a time on a
# 2-core machine. The headline pair (the default residual and pure SAC) gets 5 seeds and
# 2×STEPS agent steps each, the same budget; the ablations get 3 seeds and STEPS.
# Residual designs (agents/hyperparams/sac.yml holds the default, "decoupled"):
#   decoupled   residual hidden from AFxTSMC's observer + gate at 1e-3 rad + log-error reward
#               + action penalty 0.01, 10 N·m per unit action in decoupled space
#               (Ŵ·diag(Ŵ⁻¹)·r), trained on paper+payload (2 envs), 2×STEPS   <- the default
#   decoupled30 the same with STEPS
#   mixed       the default in torque space (the previous default), STEPS
#   long        mixed with 2×STEPS
#   mixed20     mixed with a residual scale of 20 N·m
#   penalty     mixed with a 10x larger action penalty (0.1)
#   accel       mixed with the residual in acceleration space (Ŵ(q)·5 rad/s²·a)
#   hidden      torque space, no gate, trained on payload only, 20 N·m
#   gated       residual seen by the observer, gate at 1e-3 rad, action penalty, payload only
#   logreward   gated + the log-error reward, payload only
#   naive       residual seen by the observer, no gate, no penalty, payload only
#   pure        pure SAC (the agent outputs the whole torque), payload only, 2×STEPS
#   pure30      pure SAC with STEPS
# then AFxTSMC and every agent on a full 30 s episode of the payload and the paper setups,
# and the summary over seeds. Usage: scripts/rl_study.sh [OUT] [STEPS]
set -euo pipefail
OUT=${1:-runs/rl}
STEPS=${2:-30000}
LONG=$((2 * STEPS))
mkdir -p "$OUT"
MIX="--scenario paper+payload --set n_envs=2"
TORQUE="--set env_kwargs.residual_space=torque"
SEEN="$TORQUE --set env_kwargs.hide_residual=false --set env_kwargs.log_error_weight=0.0"
jobs=()
for seed in 0 1 2 3 4; do  # the headline pair: 5 seeds
  jobs+=("--mode residual --seed $seed --out $OUT/decoupled_$seed $MIX --timesteps $LONG")
  jobs+=("--mode pure --seed $seed --out $OUT/pure_$seed --timesteps $LONG")
done
for seed in 0 1 2; do  # the ablations: 3 seeds
  jobs+=("--mode residual --seed $seed --out $OUT/decoupled30_$seed $MIX")
  jobs+=("--mode residual --seed $seed --out $OUT/mixed_$seed $MIX $TORQUE")
  jobs+=("--mode residual --seed $seed --out $OUT/long_$seed $MIX $TORQUE --timesteps $LONG")
  jobs+=("--mode residual --seed $seed --out $OUT/mixed20_$seed $MIX $TORQUE --set env_kwargs.scale=20.0")
  jobs+=("--mode residual --seed $seed --out $OUT/penalty_$seed $MIX $TORQUE --set env_kwargs.action_penalty=0.1")
  jobs+=("--mode residual --seed $seed --out $OUT/accel_$seed $MIX --set env_kwargs.residual_space=acceleration --set env_kwargs.scale=5.0")
  jobs+=("--mode residual --seed $seed --out $OUT/hidden_$seed $TORQUE --set env_kwargs.gate_error=null --set env_kwargs.scale=20.0")
  jobs+=("--mode residual --seed $seed --out $OUT/gated_$seed $SEEN --set env_kwargs.scale=20.0")
  jobs+=("--mode residual --seed $seed --out $OUT/logreward_$seed $SEEN --set env_kwargs.log_error_weight=0.1 --set env_kwargs.scale=20.0")
  jobs+=("--mode residual --seed $seed --out $OUT/naive_$seed $SEEN --set env_kwargs.gate_error=null --set env_kwargs.action_penalty=0.0 --set env_kwargs.scale=20.0")
  jobs+=("--mode pure --seed $seed --out $OUT/pure30_$seed")
done
# --scenario, --timesteps and --set given last win: the defaults here are payload and STEPS.
# A finished run (model.zip present) is skipped, so an interrupted study resumes; every job
# starts "--mode M --seed S --out DIR", so DIR is its 6th word.
printf '%s\n' "${jobs[@]}" | xargs -P 2 -I{} sh -c \
  'set -- {}; dir=$6; [ -f "$dir/model.zip" ] && exit 0;
   fara-gym train --algo sac --scenario payload --timesteps '"$STEPS"' --no-progress {} > "$dir.log" 2>&1 && echo done: {}' 
agents=()
for design in decoupled decoupled30 mixed long mixed20 penalty accel hidden gated logreward naive pure pure30; do
  for d in "$OUT"/${design}_*/; do agents+=(--agent "${d%/}"); done  # folders, not the .log files
done
for scenario in payload paper; do
  fara-gym evaluate --scenario "$scenario" --controllers A4 "${agents[@]}" --episodes 1 \
    --out "$OUT/eval_$scenario"
done
python "$(dirname "$0")/rl_summary.py" "$OUT"
