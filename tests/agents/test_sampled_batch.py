"""Training on the distribution (``suite:train``) on the batched stack: arm i of the one-world
vector env runs, bit for bit, the episodes of env i of the per-env path (SB3's DummyVecEnv
of ``SampledEpisodeEnv``s, seeded as ``agents.train.build_vec_env`` seeds them)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.vec_env import DummyVecEnv  # noqa: E402

from agents.sb3_vec import SB3VecEnv  # noqa: E402
from agents.train import build_vec_env, load_hyperparams  # noqa: E402

N = 3  # below 4: the per-env path is a DummyVecEnv (SubprocVecEnv from 4 envs)
# Short episodes (5 agent steps of 10 ms) so that 60 agent steps hold 12 episodes per arm;
# the residual acts from 10 ms on (the shipped 1.5 s would leave it off here).
SHORT = {"residual": ["env_kwargs.episode_length_s=0.05", "env_kwargs.active_after_s=0.01"],
         "pure": ["env_kwargs.episode_length_s=0.05"]}


def _paths(mode, seed):
    cfg = load_hyperparams("ppo", mode, overrides=SHORT[mode])
    assert cfg.env_kwargs["scenario"] == "suite:train"  # the shipped block's
    said = []
    ours = build_vec_env("suite:train", cfg, seed, N, log=said.append)
    theirs = build_vec_env("suite:train", cfg, seed, N, batched=False)
    assert isinstance(ours, SB3VecEnv) and not said, said  # no fallback any more
    assert isinstance(theirs, DummyVecEnv)
    return ours, theirs


def _episode(venv, i):
    return venv.envs[i].unwrapped.episode  # the per-env path's SampledEpisodeEnv i


@pytest.mark.parametrize("mode", ["residual", "pure"])
@pytest.mark.parametrize("seed", [0, 5, 1234])
def test_batched_suite_train_is_the_per_env_path_bit_for_bit(mode, seed):
    ours, theirs = _paths(mode, seed)
    arms = ours.venv.inner.arms
    np.testing.assert_array_equal(ours.reset(), theirs.reset())
    actions = np.random.default_rng(seed).uniform(-1, 1, size=(60, N, 3)).astype(np.float32)
    seen = [set() for _ in range(N)]
    acted = False  # the residual moved the arms (it is not A4 alone that is compared)
    for k, a in enumerate(actions):
        for i in range(N):  # the episode each arm is in: its plant and nominal model
            options = _episode(theirs, i).options
            assert (arms[i].payload_mass, arms[i].mismatch) == (options["payload_mass"], options["mismatch"])
            seen[i].add((options["payload_mass"], options["mismatch"]))
        o1, r1, d1, i1 = ours.step(a)
        o2, r2, d2, i2 = theirs.step(a)
        acted |= bool(np.any(ours.venv._last_residual != 0.0))
        np.testing.assert_array_equal(o1, o2, err_msg=f"step {k}")
        np.testing.assert_array_equal(r1, r2, err_msg=f"step {k}")
        np.testing.assert_array_equal(d1, d2, err_msg=f"step {k}")
        for i in np.flatnonzero(d1):
            np.testing.assert_array_equal(i1[i]["terminal_observation"], i2[i]["terminal_observation"])
            assert i1[i]["TimeLimit.truncated"] == i2[i]["TimeLimit.truncated"]
            assert i1[i]["episode"]["r"] == i2[i]["episode"]["r"]
    # Each arm went through several episodes of different plants; both nominal models of
    # the distribution were in use (two base-controller groups, arms moving between them).
    assert all(len({p for p, _ in s}) >= 2 for s in seen), seen
    assert {m for s in seen for _, m in s} == {0.15, 0.3}
    assert acted == (mode == "residual")
    ours.close()
    theirs.close()


def test_a_restored_reset_generator_redraws_the_checkpointed_episodes():
    """What agents.checkpoints.restore does for an exact resume: each arm's generator put
    back to its state at the latest reset, then a seedless reset draws the same episodes
    (plants, references, starts) into a freshly built batched env."""
    cfg = load_hyperparams("ppo", "residual", overrides=SHORT["residual"])
    venv = build_vec_env("suite:train", cfg, 3, N)
    venv.reset()
    zero = np.zeros((N, 3), dtype=np.float32)
    for _ in range(5):  # A4 alone on 50 ms episodes: every arm truncates at the 5th step
        obs, _, done, _ = venv.step(zero)
    assert done.all()
    states = venv.get_attr("reset_rng_state")
    plants = [(a.payload_mass, a.mismatch, a.reference_kind) for a in venv.venv.inner.arms]
    venv.close()
    fresh = build_vec_env("suite:train", cfg, 99, N)  # another seed: nothing carried over
    fresh._reset_seeds()
    for i, state in enumerate(states):
        fresh.env_method("restore_reset_rng", state, indices=[i])
    np.testing.assert_array_equal(fresh.reset(), obs)
    assert [(a.payload_mass, a.mismatch, a.reference_kind) for a in fresh.venv.inner.arms] == plants
    fresh.close()


def test_only_the_training_distribution_is_sampled():
    from agents.config import ResidualConfig
    from agents.sb3_vec import make_vec_env

    with pytest.raises(ValueError, match="only the training distribution"):
        make_vec_env(["suite:test"], "residual", ResidualConfig(), {}, 0, 2)


@pytest.mark.slow
def test_batched_suite_train_training_gives_the_per_env_weights(tmp_path):
    """``fara-gym train`` of the shipped residual PPO block (suite:train) with n_envs=2 on
    both paths: the same trained weights, bit for bit."""
    import torch
    from stable_baselines3 import PPO

    from agents.train import train

    fast = ["env_kwargs.episode_length_s=0.3", "env_kwargs.active_after_s=0.05", "n_steps=64",
            "batch_size=32", "n_epochs=1", "policy_kwargs.net_arch=[8, 8]"]
    weights = {}
    for batched in (True, False):
        out = tmp_path / str(batched)
        train("residual", "ppo", 256, seed=2, out=out, overrides=fast, eval_freq=10_000,
              checkpoint_freq=10_000, progress_bar=False, n_envs=2, batched=batched)
        weights[batched] = PPO.load(str(out / "model.zip"), device="cpu").policy.state_dict()
    for key, value in weights[True].items():
        assert torch.equal(value, weights[False][key]), key


# The exact resume of a batched suite:train run (SAC, 2 arms):
# tests/agents/test_agent_reliability.py::test_a_resumed_run_ends_with_the_same_model_as_an_uninterrupted_one.
