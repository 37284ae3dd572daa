"""RL agents (Stable-Baselines3, PyTorch): residual RL on top of AFxTSMC and pure RL.

Imports everything below it (environment, controllers); nothing below imports it.
"""
