"""Named, seeded episode suites: a training distribution and a disjoint held-out test suite.

An *episode* is a set of ``FaraAT2-v0`` options plus the reset seed (which draws the random
reference and the initial offset from the env's generator). Three suites:

- ``train``: a fixed sample of the training distribution (``TRAIN_DISTRIBUTION``), the
  episodes an agent trained on the distribution may have met; its numbers are labelled
  *training episodes* wherever they are reported.
- ``test``: twelve held-out episodes, an easier half (the paper's setup, random references,
  initial offsets, no disturbance) and a harder half (payload ≥ 5 kg, heavy mismatch,
  disturbance ×2). Held out by construction: reset seeds ≥ ``TEST_SEED_BASE`` (training
  draws below it), payloads 5 and 10 kg (training uses 0, 2.5, 7.5, 12.5), mismatch 0.4
  and disturbance scale 0 and 2 (training: 0.15/0.3 and 0.5/1/1.5).
- ``paper``: the paper's setup alone.
- ``design``: a larger fixed sample of the training distribution (``DESIGN_SAMPLE``
  episodes, its own generator seed), on which A4 alone fixes the residual's gate floors
  (``scripts/rl_gate_floor.py``): design constants come from training episodes only.

Training on the distribution (``fara-gym train --scenario suite:train``) draws a new
episode from ``TRAIN_DISTRIBUTION`` at every reset (``SampledEpisodeEnv``; in the batched
stack, every arm of one ``FaraAT2VectorEnv`` with ``episode_options=draw_training_episode``,
bit for bit the same episodes).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import gymnasium as gym
import numpy as np

from fara_gym.validation import check_optional_seed

TEST_SEED_BASE = 1_000_000  # reset seeds of test episodes; training draws seeds below it
SUITE_PREFIX = "suite:"


@dataclass(frozen=True)
class Episode:
    """One evaluation episode: ``options`` for ``FaraAT2Env``, the reset ``seed``, and
    ``hard`` (True for the harder half: payload ≥ 5 kg, heavy mismatch or disturbance ×2)."""

    name: str
    seed: int
    options: dict[str, Any] = field(default_factory=dict)
    hard: bool = False


# Values of the training distribution, each drawn uniformly (independently per episode).
TRAIN_DISTRIBUTION: dict[str, tuple] = {
    "reference": ("paper", "random", "random", "random"),
    "initial_position_noise": (0.0, 0.2),
    "payload_mass": (0.0, 0.0, 2.5, 7.5, 12.5),
    "disturbance_scale": (0.5, 1.0, 1.0, 1.5),
    "mismatch": (0.15, 0.15, 0.3),
}


def sample_training_episode(rng: np.random.Generator) -> Episode:
    """One episode of the training distribution (seed below ``TEST_SEED_BASE``)."""
    options = {k: v[int(rng.integers(len(v)))] for k, v in TRAIN_DISTRIBUTION.items()}
    options = {k: (float(v) if not isinstance(v, str) else v) for k, v in options.items()}
    seed = int(rng.integers(TEST_SEED_BASE))
    hard = options["payload_mass"] >= 5.0 or options["disturbance_scale"] >= 1.5 or options["mismatch"] >= 0.3
    return Episode(f"train_{seed}", seed, options, hard)


def draw_training_episode(i: int, rng: np.random.Generator) -> tuple[dict[str, Any], int]:
    """Arm ``i``'s next episode of the training distribution, drawn from its generator
    ``rng`` as ``SampledEpisodeEnv.reset`` draws it from its own: (options, reset seed),
    the ``episode_options`` of ``fara_gym.vector_env.FaraAT2VectorEnv`` (every arm draws
    from the same distribution; ``i`` is not used)."""
    episode = sample_training_episode(rng)
    return dict(episode.options), episode.seed


def _test_suite() -> list[Episode]:
    s = TEST_SEED_BASE
    rnd = {"reference": "random"}
    off = {"initial_position_noise": 0.2}
    return [
        Episode("paper", s + 0, {}),
        Episode("random_a", s + 1, dict(rnd)),
        Episode("random_b", s + 2, dict(rnd)),
        Episode("offset_paper", s + 3, dict(off)),
        Episode("offset_random", s + 4, {**rnd, **off}),
        Episode("no_disturbance", s + 5, {**rnd, "disturbance_scale": 0.0}),
        Episode("payload5_random", s + 6, {**rnd, "payload_mass": 5.0}, True),
        Episode("payload10_paper", s + 7, {"payload_mass": 10.0}, True),
        Episode("payload10_offset", s + 8, {**rnd, **off, "payload_mass": 10.0}, True),
        Episode("mismatch04_random", s + 9, {**rnd, "mismatch": 0.4}, True),
        Episode("disturbance2_random", s + 10, {**rnd, "disturbance_scale": 2.0}, True),
        Episode("mismatch04_dist2_paper", s + 11, {"mismatch": 0.4, "disturbance_scale": 2.0}, True),
    ]


FRESH_SEED_OFFSET = 100  # the ``fresh`` suite's seeds: TEST_SEED_BASE + 100 + i, beside test's + 0 … + 11


def _fresh_suite() -> list[Episode]:
    """A second held-out draw, made after every design of ``agents.study.DESIGNS`` had been
    fixed and evaluated on ``test`` (so no choice was made on it): ``test``'s twelve kinds of
    episode with fresh reset seeds, random references throughout (a paper-reference episode
    with a new seed would repeat ``test``'s), and option values neither training nor
    ``test`` uses (payload 6 and 11 kg, mismatch 0.45, disturbance ×2.25)."""
    s = TEST_SEED_BASE + FRESH_SEED_OFFSET
    rnd = {"reference": "random"}
    off = {"initial_position_noise": 0.2}
    return [
        Episode("random_c", s + 0, dict(rnd)),
        Episode("random_d", s + 1, dict(rnd)),
        Episode("random_e", s + 2, dict(rnd)),
        Episode("offset_random_b", s + 3, {**rnd, **off}),
        Episode("offset_random_c", s + 4, {**rnd, **off}),
        Episode("no_disturbance_b", s + 5, {**rnd, "disturbance_scale": 0.0}),
        Episode("payload6_random", s + 6, {**rnd, "payload_mass": 6.0}, True),
        Episode("payload11_random", s + 7, {**rnd, "payload_mass": 11.0}, True),
        Episode("payload11_offset", s + 8, {**rnd, **off, "payload_mass": 11.0}, True),
        Episode("mismatch045_random", s + 9, {**rnd, "mismatch": 0.45}, True),
        Episode("disturbance225_random", s + 10, {**rnd, "disturbance_scale": 2.25}, True),
        Episode("mismatch045_dist225", s + 11, {**rnd, "mismatch": 0.45, "disturbance_scale": 2.25}, True),
    ]


def sample_suite(n: int, seed: int) -> list[Episode]:
    """``n`` episodes of the training distribution drawn with generator ``seed`` (the
    ``train`` and ``design`` suites are two such samples)."""
    rng = np.random.default_rng(seed)
    return [sample_training_episode(rng) for _ in range(n)]


DESIGN_SAMPLE = 40  # episodes of the ``design`` suite (A4 alone: ~2 s of one core each)


SUITES: dict[str, Callable[[], list[Episode]]] = {
    "test": _test_suite,
    "fresh": _fresh_suite,
    "train": lambda: sample_suite(8, seed=7),
    "design": lambda: sample_suite(DESIGN_SAMPLE, seed=11),
    "paper": lambda: [Episode("paper", 0, {})],
}


def suite(name: str) -> list[Episode]:
    """The episodes of suite ``name``; ``ValueError`` lists the choices otherwise."""
    if name not in SUITES:
        raise ValueError(f"unknown suite {name!r}; choose from {', '.join(SUITES)}")
    return SUITES[name]()


def is_suite_scenario(spec: str) -> bool:
    """``"suite:train"``: train on the distribution instead of a fixed scenario."""
    return str(spec).startswith(SUITE_PREFIX)


class SampledEpisodeEnv(gym.Env):
    """A fresh episode of the training distribution at every reset.

    ``factory(options)`` builds the (wrapped) env of one episode; it is rebuilt at each
    reset because the payload and the mismatch change the plant and the base controller's
    nominal model, which are fixed at construction. The episode is drawn from this env's
    ``np_random`` (seeded by ``reset(seed=...)``), so a seeded training run is reproducible.
    """

    def __init__(self, factory: Callable[[dict[str, Any]], gym.Env]) -> None:
        self._factory = factory
        self._env = factory({})
        self.observation_space = self._env.observation_space
        self.action_space = self._env.action_space
        self.episode: Episode | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        # Drawn from gymnasium's own generator: seeded here, and saved and restored with
        # the env by the exact resume of agents/checkpoints.py.
        super().reset(seed=check_optional_seed("seed", seed))
        self.episode = sample_training_episode(self.np_random)
        self._env.close()
        self._env = self._factory(dict(self.episode.options))
        obs, info = self._env.reset(seed=self.episode.seed)
        return obs, dict(info, episode=self.episode.name)

    def step(self, action):
        return self._env.step(action)

    @property
    def unwrapped_env(self) -> gym.Env:
        return self._env

    def close(self) -> None:
        self._env.close()
