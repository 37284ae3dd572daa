# TD3 hyperparameters in RL Baselines3 Zoo's own format (see sac.yml for the keys);
# noise_type/noise_std are the Zoo's action-noise keys.
FaraAT2Residual-v0:
  n_timesteps: 60000
  policy: agents.policies.ResidualTD3Policy   # MlpPolicy with a zero last actor layer
  n_envs: 1
  normalize: {norm_obs: true, norm_reward: false, clip_obs: 10.0}
  env_kwargs: {scenario: payload, base: A4, action_repeat: 10, scale: 10.0, gate_error: 0.001, action_penalty: 0.01, log_error_weight: 0.1, hide_residual: true, residual_space: decoupled, episode_length_s: 6.0}
  noise_type: normal
  noise_std: 0.1
  learning_rate: 0.001
  buffer_size: 100000
  learning_starts: 1000
  batch_size: 256
  gamma: 0.98
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: {net_arch: [64, 64]}
FaraAT2Pure-v0:
  n_timesteps: 60000
  policy: MlpPolicy
  n_envs: 1
  normalize: {norm_obs: true, norm_reward: false, clip_obs: 10.0}
  env_kwargs: {scenario: payload, action_repeat: 10, scale: [100.0, 300.0, 150.0], action_penalty: 0.0, episode_length_s: 6.0}
  noise_type: normal
  noise_std: 0.1
  learning_rate: 0.001
  buffer_size: 100000
  learning_starts: 1000
  batch_size: 256
  gamma: 0.98
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: {net_arch: [64, 64]}
