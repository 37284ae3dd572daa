"""The idle pool of closed envs' PyBullet worlds (fara_gym/bullet_pool.py: ``_IDLE``) stays small
in memory whatever arms the closed envs had."""

from __future__ import annotations

import gymnasium as gym

import fara_gym  # noqa: F401  (registers FaraAT2-v0)
from fara_gym import bullet_pool as sim


def _resident_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 2**20


def test_closed_envs_of_many_plants_do_not_pile_up_idle_clients():
    # The pool was bounded in arms (256) only, but a PyBullet client costs ~28 MB resident
    # however few arms it holds (measured: 30 idle one-arm worlds, +845 MB): 256 closed
    # envs of distinct payloads (a payload sweep) kept ~7 GB alive. 40 of them here.
    sim.drain_idle()
    before = _resident_mb()
    try:
        for k in range(40):
            env = gym.make("FaraAT2-v0", payload_mass=0.5 + k)
            env.reset(seed=k)
            env.close()
        # Unbounded: 40 clients, ~1.1 GB. 600 MB leaves room for the few clients a pool
        # may keep and the allocator's slack, and is still half of the unbounded growth.
        assert _resident_mb() - before < 600.0
        assert len(sim.idle_clients()) <= 8
    finally:
        sim.drain_idle()
