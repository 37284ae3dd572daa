"""RL agents (Stable-Baselines3, PyTorch): residual RL on top of a base controller and pure RL.

Imports everything below it (environment, controllers); nothing below imports it.
``fara_gym`` names two of its functions by string as Gymnasium entry points
(``agents.envs:make_residual``, ``agents.envs:make_pure``), which Gymnasium imports only
when such an env is made.
"""
