"""Experiments on top of the environment and the controllers: rollouts, metrics, the
paper's reproduction. Nothing in the environment core imports this package."""
