residual:
  n_envs: 2
  learning_rate: 0.0003
  n_steps: 512
  batch_size: 128
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  policy_kwargs: {net_arch: [64, 64], log_std_init: -2.0}
  normalize_obs: true
  wrapper: {action_repeat: 10, scale: 10.0, gate_error: 0.005, gate_floor: 0.005, active_after_s: 1.5, action_penalty: 0.01, log_error_weight: 0.1, hide_residual: true, residual_space: decoupled, features: no_time, residual_filter_s: 0.2}
  env: {episode_length_s: 8.0}
pure:
  n_envs: 2
  learning_rate: 0.0003
  n_steps: 512
  batch_size: 128
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  policy_kwargs: {net_arch: [64, 64]}
  normalize_obs: true
  wrapper: {action_repeat: 10, scale: [100.0, 300.0, 150.0], action_penalty: 0.0, features: no_time, termination_penalty: 10000.0}
  env: {episode_length_s: 8.0}
