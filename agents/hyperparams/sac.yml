# SAC hyperparameters, RL-Zoo style: one block per mode, overridable with
# `fara-gym train --set key=value`. Keys under `policy_kwargs` go to the policy;
# `wrapper` to agents.wrappers.ControllerActionWrapper; `env` to the training env.
residual:
  n_envs: 1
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
  normalize_obs: true
  wrapper: {action_repeat: 10, scale: 10.0, gate_error: 0.005, gate_floor: 0.005, active_after_s: 1.5, action_penalty: 0.01, log_error_weight: 0.1, hide_residual: true, residual_space: decoupled, features: no_time, residual_filter_s: 0.2}
  env: {episode_length_s: 8.0}
pure:
  n_envs: 1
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
  normalize_obs: true
  wrapper: {action_repeat: 10, scale: [100.0, 300.0, 150.0], action_penalty: 0.0, features: no_time, termination_penalty: 10000.0}
  env: {episode_length_s: 8.0}
