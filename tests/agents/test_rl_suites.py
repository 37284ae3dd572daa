"""Held-out episode suites, the residual's by-construction bound, and the harm table."""

from __future__ import annotations

import numpy as np
import pytest

from agents.suite_eval import harm, relative, summary
from agents.suites import (TEST_SEED_BASE, TRAIN_DISTRIBUTION, Episode, SampledEpisodeEnv,
                           sample_training_episode, suite)
from agents.config import ResidualConfig
from agents.wrappers import ResidualAction, wrap_agent_env
from controllers import AFxTSMC
from fara_gym.env import FaraAT2Env
from fara_gym.spaces import OBS


# ------------------------------------------------------------------ suites
@pytest.mark.parametrize("name", ["test", "fresh"])
def test_held_out_suites_are_disjoint_from_the_training_distribution(name):
    test = suite(name)
    rng = np.random.default_rng(123)
    train = [sample_training_episode(rng) for _ in range(2000)]
    assert all(ep.seed >= TEST_SEED_BASE for ep in test)
    assert all(ep.seed < TEST_SEED_BASE for ep in train)
    assert len({ep.name for ep in test}) == len(test) == 12
    # Every non-default option value of a test episode lies outside the training values.
    for ep in test:
        for key in ("payload_mass", "mismatch", "disturbance_scale"):
            if key in ep.options:
                assert ep.options[key] not in TRAIN_DISTRIBUTION[key], (ep.name, key)
    # 2000 draws cover every training value (so the check above is against what is trained on).
    for key, values in TRAIN_DISTRIBUTION.items():
        assert {ep.options[key] for ep in train} == set(values)


def test_fresh_suite_shares_nothing_with_the_test_suite():
    fresh, test = suite("fresh"), suite("test")
    assert not {e.seed for e in fresh} & {e.seed for e in test}
    assert not {e.name for e in fresh} & {e.name for e in test}
    # Every option value that differs from the env's default is one test never uses either.
    for key in ("payload_mass", "mismatch", "disturbance_scale"):
        used = {e.options[key] for e in test if key in e.options}
        for e in fresh:
            if key in e.options and e.options[key] != 0.0:  # ×0 disturbance: the one shared kind
                assert e.options[key] not in used, (e.name, key)
    # A paper-reference episode depends on its seed only through q(0)'s offset: all random here.
    assert all(e.options.get("reference") == "random" for e in fresh)


@pytest.mark.parametrize("name", ["test", "fresh"])
def test_hard_half_is_exactly_payload_mismatch_or_doubled_disturbance(name):
    test = suite(name)
    for ep in test:
        o = ep.options
        expected = (o.get("payload_mass", 0.0) >= 5.0 or o.get("mismatch", 0.15) >= 0.4
                    or o.get("disturbance_scale", 1.0) >= 2.0)
        assert ep.hard == expected, ep.name
    assert sum(ep.hard for ep in test) == 6


def test_unknown_suite_is_named():
    with pytest.raises(ValueError, match="unknown suite 'nope'.*test"):
        suite("nope")


def test_sampled_episode_env_is_seeded_and_varies():
    def episodes(seed):
        env = SampledEpisodeEnv(lambda opts: FaraAT2Env(**opts, episode_length_s=0.01))
        names = [env.reset(seed=seed)[1]["episode"]] + [env.reset()[1]["episode"] for _ in range(5)]
        env.close()
        return names

    a, b, c = episodes(3), episodes(3), episodes(4)
    assert a == b and a != c
    assert len(set(a)) > 1


def test_sampled_episode_env_builds_each_episodes_plant():
    built = []

    def factory(opts):
        built.append(opts)
        return FaraAT2Env(**opts, episode_length_s=0.01)

    env = SampledEpisodeEnv(factory)
    for s in range(30):
        env.reset(seed=s)
        assert built[-1] == env.episode.options
    env.close()
    assert {b.get("payload_mass") for b in built[1:]} == set(TRAIN_DISTRIBUTION["payload_mass"])


# ------------------------------------------------------------------ the gate's bound
def ControllerActionWrapper(env, mode="residual", **options):  # noqa: N802
    """The agent's wrapper stack with ``ResidualConfig`` options (the tests' shorthand)."""
    return wrap_agent_env(env, mode, ResidualConfig(**options))


def _ra(stack) -> ResidualAction:
    """The residual action wrapper inside the agent's stack."""
    env = stack
    while not isinstance(env, ResidualAction):
        env = env.env
    return env


def _a4_alone(options, seconds):
    env = FaraAT2Env(**options, episode_length_s=seconds)
    policy = AFxTSMC.from_env(env)
    obs, _ = env.reset(seed=5)
    e, u, start = [], [], np.ones(1, bool)
    trunc = term = False
    while not (trunc or term):
        a, _ = policy.predict(obs[None], episode_start=start)
        start[:] = False
        obs, _, term, trunc, info = env.step(a[0])
        e.append(info["tracking_error"])
        u.append(info["applied_torque"])
    env.close()
    return np.array(e), np.array(u)


def _gated(options, seconds, actions, **kw):
    env = ControllerActionWrapper(FaraAT2Env(**options, episode_length_s=seconds),
                                  scale=10.0, gate_error=5e-3, hide_residual=True,
                                  residual_space="decoupled", **kw)
    env.reset(seed=5)
    e, u, k = [], [], 0
    trunc = term = False
    while not (trunc or term):
        _, _, term, trunc, info = env.step(actions(k))
        e.append(info["substeps"]["tracking_error"])
        u.append(info["substeps"]["applied_torque"])
        k += 1
    env.close()
    return np.concatenate(e), np.concatenate(u)


GATED = dict(gate_floor=5e-3, active_after_s=1.5, residual_filter_s=0.2)
rng_actions = np.random.default_rng(0).uniform(-1, 1, size=(1000, 3))


@pytest.mark.parametrize("options,actions", [
    ({}, lambda k: np.ones(3)),                                   # the paper's setup, full action
    ({"reference": "random"}, lambda k: rng_actions[k]),          # a random reference, random actions
    ({"disturbance_scale": 0.0}, lambda k: -np.ones(3)),          # no disturbance
    ({"initial_position_noise": 0.2}, lambda k: rng_actions[k]),  # an initial offset
])
def test_gated_residual_is_the_base_controller_bit_for_bit_where_it_is_precise(options, actions):
    # 2.5 s: the residual is allowed from 1.5 s, where A4 holds every joint below 5e-3 rad
    # in these episodes (asserted), so the gate keeps it exactly 0 whatever the agent does.
    e_ref, u_ref = _a4_alone(options, 2.5)
    assert np.abs(e_ref[1500:]).max() < 5e-3
    e, u = _gated(options, 2.5, actions, **GATED)
    np.testing.assert_array_equal(e, e_ref)
    np.testing.assert_array_equal(u, u_ref)


def test_without_the_dead_band_the_same_agent_changes_the_run():
    # The bound comes from the dead band and the start time: the proportional gate alone
    # (gate_floor 0) lets the same actions through, and the run differs from A4's.
    e_ref, _ = _a4_alone({}, 2.5)
    e, _ = _gated({}, 2.5, lambda k: np.ones(3))
    assert np.abs(e - e_ref).max() > 1e-6


def test_residual_filter_is_a_first_order_lag_of_the_residual():
    # Torque space, gate off, a constant action: the applied residual after k physics steps
    # is r·(1 − exp(−k·dt/T)) exactly as the discretised lag gives it, on every joint.
    def residuals(filter_s):
        env = ControllerActionWrapper(FaraAT2Env(), action_repeat=1,
                                      scale=10.0, residual_filter_s=filter_s, hide_residual=True)
        env.reset(seed=0)
        out = []
        for _ in range(50):
            env.step(np.array([1.0, -0.5, 0.25]))
            out.append(_ra(env)._last_residual.copy())
        env.close()
        return np.array(out)

    k = np.arange(1, 51)[:, None]
    expected = np.array([10.0, -5.0, 2.5]) * (1.0 - np.exp(-k * 1e-3 / 0.02))
    # Rounding of the recursion r += g·(r_raw − r) over 50 steps: a few ulp of 10 N·m.
    np.testing.assert_allclose(residuals(0.02), expected, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(residuals(0.0), np.tile([10.0, -5.0, 2.5], (50, 1)))


def test_gate_opens_above_the_floor_and_only_after_the_start_time():
    env = ControllerActionWrapper(FaraAT2Env(), scale=10.0,
                                  gate_error=5e-3, **GATED)
    env.reset(seed=0)
    obs = env.unwrapped._batch.obs[0].copy()
    a = np.ones(3)
    obs[OBS.time] = 2.0
    obs[OBS.q] = obs[OBS.q_ref] + np.array([0.0, 0.0, 4.9e-3])    # every joint inside the floor
    assert np.all(_ra(env).residual(obs, a) == 0.0)
    obs[OBS.q] = obs[OBS.q_ref] + np.array([0.0, 0.0, 7.5e-3])    # joint 3 halfway up the ramp
    res = _ra(env).residual(obs, a)
    assert np.any(res != 0.0)
    # In torque space the halfway gate halves joint 3's residual and leaves the others at 0.
    _ra(env).residual_space = "torque"
    np.testing.assert_allclose(_ra(env).residual(obs, a), [0.0, 0.0, 5.0], rtol=1e-12)
    obs[OBS.time] = 1.0                                           # before active_after_s
    assert np.all(_ra(env).residual(obs, a) == 0.0)
    env.close()


@pytest.mark.parametrize("joint", [0, 1, 2])
def test_per_joint_gate_floor_opens_only_the_joint_outside_its_own_floor(joint):
    floors = np.array([1e-5, 4e-5, 6e-5])
    env = ControllerActionWrapper(FaraAT2Env(), scale=10.0, gate_error=1e-5, residual_space="torque",
                                  gate_floor=floors.tolist(), active_after_s=1.5)
    env.reset(seed=0)
    obs = env.unwrapped._batch.obs[0].copy()
    obs[OBS.time] = 2.0
    inside = 0.99 * floors                           # every joint just inside its own floor
    obs[OBS.q] = obs[OBS.q_ref] + inside
    assert np.all(_ra(env).residual(obs, np.ones(3)) == 0.0)
    # One joint half a ramp (0.5e-5 rad) above its own floor, the others inside theirs:
    # 5 N·m on that joint only. The same offset on a joint with a larger floor stays shut,
    # which a single scalar floor could not do.
    err = inside.copy()
    err[joint] = floors[joint] + 0.5e-5
    obs[OBS.q] = obs[OBS.q_ref] + err
    expected = np.zeros(3)
    expected[joint] = 5.0
    np.testing.assert_allclose(_ra(env).residual(obs, np.ones(3)), expected, rtol=1e-9, atol=0)
    env.close()


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_restoring_only_keeps_just_the_residual_that_pushes_toward_the_reference(sign):
    env = ControllerActionWrapper(FaraAT2Env(), scale=10.0, residual_space="torque", restoring_only=True)
    env.reset(seed=0)
    obs = env.unwrapped._batch.obs[0].copy()
    obs[OBS.q] = obs[OBS.q_ref] + sign * np.array([1e-3, -1e-3, 1e-3])
    a = np.array([1.0, 1.0, -1.0])
    # e = sign·(+, −, +): with sign +1 only joint 2's +10 N·m (against e2 < 0) and joint 3's
    # −10 N·m restore; with sign −1 only joint 1's +10 N·m does.
    expected = np.array([0.0, 10.0, -10.0]) if sign > 0 else np.array([10.0, 0.0, 0.0])
    np.testing.assert_array_equal(_ra(env).residual(obs, a), expected)
    _ra(env).restoring_only = False
    np.testing.assert_array_equal(_ra(env).residual(obs, a), 10.0 * a)
    env.close()
    # The batched stack implements it too (tests/agents/test_vector_residual.py, bit for bit).
    from agents.vector_residual import unbatched_reason
    assert unbatched_reason(ResidualConfig(restoring_only=True)) is None


def test_default_residual_is_a4_bit_for_bit_where_a4_stays_inside_the_default_floors():
    # The shipped design (sac.yml's floors, [1.2e-5, 4.6e-5, 5.9e-5] rad): on the paper's
    # setup A4 keeps every joint inside them after 1.5 s (asserted), so full and random
    # actions leave the run A4's exactly.
    # sac.yml is read through TrainConfig, which checks its keys against SB3's classes.
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("yaml")
    from agents.train import load_hyperparams
    from agents.config import split_env_kwargs

    kw = {k: v for k, v in load_hyperparams("sac", "residual").env_kwargs.items()
          if k not in ("scenario", "episode_length_s")}
    _, cfg, _ = split_env_kwargs(kw, "residual")
    floors = np.asarray(cfg.gate_floor)
    assert floors.shape == (3,)
    e_ref, u_ref = _a4_alone({}, 2.5)
    assert np.all(np.abs(e_ref[1500:]).max(axis=0) < floors)
    for actions in (lambda k: np.ones(3), lambda k: rng_actions[k]):
        env = wrap_agent_env(FaraAT2Env(episode_length_s=2.5), "residual", cfg)
        env.reset(seed=5)
        e, u, k, done = [], [], 0, False
        while not done:
            _, _, term, trunc, info = env.step(actions(k))
            e.append(info["substeps"]["tracking_error"])
            u.append(info["substeps"]["applied_torque"])
            k, done = k + 1, term or trunc
        env.close()
        np.testing.assert_array_equal(np.concatenate(e), e_ref)
        np.testing.assert_array_equal(np.concatenate(u), u_ref)


def test_gate_floor_rule_is_a_multiple_of_a_percentile_rounded_up():
    from agents.suite_eval import gate_floor_rule

    # Four episodes: the 75th percentile (linear interpolation) of 1, 2, 3, 4 is 3.25.
    m = np.array([[1.0, 10.0, 0.1], [2.0, 20.0, 0.2], [3.0, 30.0, 0.3], [4.0, 40.0, 0.4]]) * 1e-6
    np.testing.assert_allclose(gate_floor_rule(m), [3.3e-5, 3.3e-4, 3.3e-6], rtol=1e-12)
    np.testing.assert_allclose(gate_floor_rule(m, percentile=100.0, multiple=1.0), [4e-6, 4e-5, 4e-7], rtol=1e-12)
    # A tail of lost episodes (1e-1 rad) beyond the percentile does not move the floor.
    lost = np.vstack([m, [[1e-1, 1e-1, 1e-1]]])
    assert np.all(gate_floor_rule(lost) <= 10 * 4e-6 * np.array([1, 10, 0.1]) + 1e-18)
    for bad in (np.zeros((0, 3)), np.ones((3, 2)), np.array([[1.0, np.nan, 1.0]])):
        with pytest.raises(ValueError, match="max_abs_error_steady"):
            gate_floor_rule(bad)


def test_design_suite_is_a_training_sample_disjoint_from_the_test_suite():
    design, test = suite("design"), suite("test")
    assert len(design) == 40 and len({e.seed for e in design}) == 40
    assert all(e.seed < TEST_SEED_BASE for e in design)
    assert not {e.seed for e in design} & {e.seed for e in test}
    for e in design:
        assert all(e.options[k] in TRAIN_DISTRIBUTION[k] for k in TRAIN_DISTRIBUTION)
    assert [e.name for e in design[:8]] != [e.name for e in suite("train")]  # its own sample


@pytest.mark.parametrize("kwargs,match", [
    ({"gate_floor": [1e-3, 1e-3], "gate_error": 1e-3}, "gate_floor must be 3 numbers"),
    ({"gate_floor": [1e-3, -1e-3, 1e-3], "gate_error": 1e-3}, r"gate_floor\[1\]"),
    ({"gate_floor": [0.0, 0.0, 1e-3]}, "gate_floor > 0 needs gate_error"),
    ({"gate_floor": -1e-3, "gate_error": 1e-3}, "gate_floor"),
    ({"gate_floor": 1e-3}, "gate_floor > 0 needs gate_error"),
    ({"active_after_s": -1.0}, "active_after_s"),
    ({"active_after_s": float("nan")}, "active_after_s"),
    ({"features": "clock"}, "features"),
    ({"termination_penalty": -1.0}, "termination_penalty"),
    ({"residual_filter_s": -0.1}, "residual_filter_s"),
])
def test_bad_wrapper_options_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ControllerActionWrapper(FaraAT2Env(), **kwargs)


def test_no_time_features_do_not_see_the_clock():
    env = ControllerActionWrapper(FaraAT2Env(), features="no_time")
    obs, _ = env.reset(seed=0)
    assert obs.shape == env.observation_space.shape == (18,)
    raw = env.unwrapped._batch.obs[0].copy()
    late = raw.copy()
    late[OBS.time] = 7.3
    from agents.wrappers import agent_features

    np.testing.assert_array_equal(agent_features(raw, np.ones(3), np.ones(3), "no_time"),
                                  agent_features(late, np.ones(3), np.ones(3), "no_time"))
    assert not np.array_equal(agent_features(raw, np.ones(3), np.ones(3)),
                              agent_features(late, np.ones(3), np.ones(3)))
    env.close()


def test_termination_penalty_is_charged_once_on_divergence():
    def total(penalty):
        env = ControllerActionWrapper(FaraAT2Env(), mode="pure", scale=1000.0, termination_penalty=penalty)
        env.reset(seed=0)
        rewards, term = [], False
        while not term:
            _, r, term, trunc, info = env.step(np.ones(3))
            rewards.append(r)
            assert not trunc
        env.close()
        return np.array(rewards), info["termination_reason"]

    r0, why = total(0.0)
    r1, _ = total(1234.0)
    assert why  # full torque leaves the workspace
    np.testing.assert_array_equal(r0[:-1], r1[:-1])
    assert r0[-1] - r1[-1] == pytest.approx(1234.0, rel=1e-12)


# ------------------------------------------------------------------ harm table
def _ep(steady, max_e, terminated=False):
    return {"rmse_transient": [1.0, 1.0, 1.0], "rmse_steady": steady, "max_abs_error_steady": max_e,
            "chattering": [1.0, 1.0, 1.0], "terminated": terminated}


def test_harm_counts_episodes_worse_by_more_than_five_percent_on_any_joint():
    base = {"a": _ep([1.0, 1.0, 1.0], [1.0, 1.0, 1.0]), "b": _ep([1.0, 1.0, 1.0], [1.0, 1.0, 1.0]),
            "c": _ep([1.0, 1.0, 1.0], [1.0, 1.0, 1.0]), "d": _ep([np.nan] * 3, [np.nan] * 3, True)}
    cand = {"a": _ep([1.049, 0.1, 0.1], [1.0, 1.0, 1.0]),        # +4.9%: not harm
            "b": _ep([0.1, 0.1, 0.1], [1.0, 1.06, 1.0]),         # max |e| +6% on J2: harm
            "c": _ep([np.nan] * 3, [np.nan] * 3, True),          # diverges where A4 does not
            "d": _ep([0.5, 0.5, 0.5], [0.5, 0.5, 0.5])}          # A4 diverged, candidate did not
    h = harm(cand, base)
    assert h["harmed"] == ["b", "c"]
    assert h["fraction"] == 0.5
    assert h["worst"] == np.inf and h["worst_at"].startswith("c ")
    rel = relative(cand, base, "rmse_steady")
    np.testing.assert_allclose(rel[0], [0.049, -0.9, -0.9], rtol=1e-9)
    np.testing.assert_array_equal(rel[3], [-1.0, -1.0, -1.0])


def test_summary_medians_split_easy_and_hard_and_find_the_worst_joint():
    episodes = [Episode("e", 0), Episode("h1", 1, hard=True), Episode("h2", 2, hard=True)]
    base = {"e": _ep([1.0, 1.0, 2.0], [1.0] * 3), "h1": _ep([1.0, 4.0, 1.0], [1.0] * 3),
            "h2": _ep([3.0, 1.0, 1.0], [1.0] * 3)}
    cand = {"e": _ep([1.0, 1.0, 1.0], [1.0] * 3), "h1": _ep([1.0, 1.0, 1.0], [1.0] * 3),
            "h2": _ep([1.5, 1.0, 1.0], [1.0] * 3)}
    s = summary({"A4": base, "x": cand}, episodes)["x"]
    assert s["easy"]["rel_steady_worst_joint"] == pytest.approx(-0.5)
    # h1: joint 2 4 -> 1 (-75%), h2: joint 1 3 -> 1.5 (-50%); median -62.5%
    assert s["hard"]["rel_steady_worst_joint"] == pytest.approx(-0.625)
    assert s["harm"]["fraction"] == 0.0


def test_evaluate_suite_writes_tables_and_compares_with_a4(tmp_path):
    from agents.suite_eval import evaluate_suite

    report = evaluate_suite("paper", ["CT"], [], tmp_path / "ev", duration_s=2.0, progress=False)
    assert set(report["results"]) == {"A4", "CT"}  # A4 is always there: the harm baseline
    md = (tmp_path / "ev" / "evaluation.md").read_text()
    assert "| CT | 100% |" in md  # CT's steady state is ~1e-2 rad against A4's ~1e-7
    assert (tmp_path / "ev" / "evaluation.json").is_file()


def test_cli_evaluate_suite_refuses_bad_suite_before_work(tmp_path, capsys):
    from fara_app.cli import main

    out = tmp_path / "out"
    assert main(["evaluate", "--suite", "nope", "--controllers", "A4", "--out", str(out)]) == 2
    assert "--suite" in capsys.readouterr().err
    assert main(["evaluate", "--suite", "test", "--duration", "1.0", "--out", str(out)]) == 2
    assert "--duration" in capsys.readouterr().err
    assert not out.exists()


def test_evaluate_help_names_every_suite():
    # The CLI's parser is built without importing agents, so its help lists the suites by
    # hand: this keeps the list in step with SUITES.
    from agents.suites import SUITES
    from fara_app.cli import build_parser

    evaluate = next(a for a in build_parser()._actions if a.dest == "command").choices["evaluate"]
    text = next(a for a in evaluate._actions if a.dest == "suite").help
    listed = text[text.index("(") + 1:text.index(")")].split(", ")
    assert sorted(listed) == sorted(SUITES)
