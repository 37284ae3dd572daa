# PPO hyperparameters in RL Baselines3 Zoo's own format (see sac.yml for the keys).
FaraAT2Residual-v0:
  n_timesteps: 60000
  policy: agents.policies.ResidualPPOPolicy   # MlpPolicy with a zero action head
  n_envs: 2
  normalize: {norm_obs: true, norm_reward: false, clip_obs: 10.0}
  env_kwargs: {scenario: "suite:train", base: A4, action_repeat: 10, scale: 10.0, gate_error: 5.9e-5, gate_floor: [1.2e-5, 4.6e-5, 5.9e-5], active_after_s: 1.5, residual_filter_s: 0.2, action_penalty: 0.01, log_error_weight: 0.1, hide_residual: true, residual_space: decoupled, features: no_time, episode_length_s: 8.0}
  learning_rate: 0.0003
  n_steps: 512
  batch_size: 128
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  policy_kwargs: {net_arch: [64, 64], log_std_init: -2.0}
FaraAT2Pure-v0:
  n_timesteps: 60000
  policy: MlpPolicy
  n_envs: 2
  # Rewards normalised (the Zoo's usual PPO setting): unnormalised, a 3 rad error costs ~10 per
  # physics step and leaving the workspace 1e4, and PPO never learned to hold the arm up
  # (docs/rl_results.md, Pure RL: 2-3.5 rad at 600k; with it 0/12 test episodes lost at 200k).
  normalize: {norm_obs: true, norm_reward: true, clip_obs: 10.0}
  env_kwargs: {scenario: "suite:train", action_repeat: 10, scale: [100.0, 300.0, 150.0], action_penalty: 0.0, features: no_time, termination_penalty: 10000.0, episode_length_s: 8.0}
  learning_rate: 0.0003
  n_steps: 512
  batch_size: 128
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  policy_kwargs: {net_arch: [64, 64]}
