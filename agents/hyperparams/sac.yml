# SAC hyperparameters in RL Baselines3 Zoo's own format: one block per env id, read as is by
#   fara-gym train --mode residual --algo sac ...            (FaraAT2Residual-v0)
#   python -m rl_zoo3.train --algo sac --env FaraAT2Residual-v0 --gym-packages agents \
#       --conf-file agents/hyperparams/sac.yml
# Zoo keys: n_timesteps, policy, n_envs, normalize (VecNormalize arguments), env_kwargs
# (scenario, the wrapper's ResidualConfig fields and FaraAT2-v0 options, one mapping);
# every other key is an argument of stable_baselines3.SAC. `--set key=value` (fara-gym) or
# `--hyperparams key:value` (Zoo) override them; dotted keys reach into env_kwargs.
# Residual gate (docs/rl_results.md, fixed before any agent met the test suite):
#   gate_floor [rad] per joint = 10 x the 75th percentile of A4's max |e_i| after 1.5 s on
#   the 40 training-distribution episodes of the `design` suite (scripts/rl_gate_floor.py,
#   agents.suite_eval.gate_floor_rule): the residual of joint i is exactly 0 while
#   |e_i| <= gate_floor_i, so wherever A4 keeps every joint within a decade of its usual
#   precision the run is A4's bit for bit; gate_error (the ramp's width) = joint 3's floor.
FaraAT2Residual-v0:
  n_timesteps: 20000
  policy: agents.policies.ResidualSACPolicy   # MlpPolicy with a zero mean head
  n_envs: 2
  normalize: {norm_obs: true, norm_reward: false, clip_obs: 10.0}
  env_kwargs: {scenario: "suite:train", base: A4, action_repeat: 10, scale: 10.0, gate_error: 5.9e-5, gate_floor: [1.2e-5, 4.6e-5, 5.9e-5], active_after_s: 1.5, residual_filter_s: 0.2, action_penalty: 0.01, log_error_weight: 0.1, hide_residual: true, residual_space: decoupled, features: no_time, episode_length_s: 8.0}
  learning_rate: 0.0003
  buffer_size: 100000
  learning_starts: 1000
  batch_size: 256
  gamma: 0.98
  tau: 0.01
  train_freq: 1
  gradient_steps: 1
  ent_coef: auto
  policy_kwargs: {net_arch: [64, 64], log_std_init: -3.0}
FaraAT2Pure-v0:
  n_timesteps: 60000
  policy: MlpPolicy
  n_envs: 1
  normalize: {norm_obs: true, norm_reward: false, clip_obs: 10.0}
  env_kwargs: {scenario: "suite:train", action_repeat: 10, scale: [100.0, 300.0, 150.0], action_penalty: 0.0, features: no_time, termination_penalty: 10000.0, episode_length_s: 8.0}
  learning_rate: 0.0003
  buffer_size: 100000
  learning_starts: 1000
  batch_size: 256
  gamma: 0.98
  tau: 0.01
  train_freq: 1
  gradient_steps: 1
  ent_coef: auto
  policy_kwargs: {net_arch: [64, 64]}
