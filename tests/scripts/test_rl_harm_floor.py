"""scripts/rl_harm_floor.py: A4 against A4 plus a constant negligible residual."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]

pytest.importorskip("yaml")  # the shipped block is read from agents/hyperparams/sac.yml


def _load():
    spec = importlib.util.spec_from_file_location("rl_harm_floor", ROOT / "scripts" / "rl_harm_floor.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_constant_agent_answers_every_row():
    mod = _load()
    agent = mod.ConstantAgent(np.array([0.0, 0.0, 1e-7]))
    action, state = agent.predict(np.zeros((4, 18), dtype=np.float32), episode_start=np.ones(4, bool))
    assert action.shape == (4, 3) and state is None
    assert np.all(action[:, 2] == np.float32(1e-7)) and not action[:, :2].any()


def test_candidates_are_the_shipped_block_with_and_without_its_gate():
    pytest.importorskip("stable_baselines3")  # the block is read through agents.train (the rl extra)
    mod = _load()
    config = mod.shipped_block()
    cands = mod.candidates([1e-3], joint=3, config=config)
    assert [label for label, _ in cands] == ["A4", "gated 0.001 N·m on J3", "ungated 0.001 N·m on J3"]
    # The action is the torque in units of the block's scale on that joint only.
    from fara_gym.env import FaraAT2Env

    env = FaraAT2Env(episode_length_s=2.0)
    try:
        wrapped, agent = cands[1][1](env)
        assert np.allclose(agent.action, [0.0, 0.0, 1e-3 / config.scale_vector[2]], rtol=1e-6)  # float32 of the ratio
        inner = wrapped.get_wrapper_attr("gate_floor")
        assert np.array_equal(inner, np.asarray(config.gate_floor, float) * np.ones(3))
    finally:
        env.close()


@pytest.mark.slow  # four 2.5 s episodes through the wrapper stack: ~5 s on the shared machine
def test_gated_residual_is_a4_bit_for_bit_where_a4_stays_inside_the_floors():
    pytest.importorskip("stable_baselines3")
    from agents.suite_eval import run_suite
    from agents.suites import Episode

    mod = _load()
    # The paper's setup: A4 holds every joint within 3e-6 rad after 1.5 s, under the floors
    # (1.2e-5, 4.6e-5, 5.9e-5 rad), so the gated residual is 0 at every step; ungated, the
    # same torque from 1.5 s on changes the run.
    paper = Episode("paper", seed=0)
    res = run_suite([paper], mod.candidates([1e-3], joint=3), duration_s=2.5, progress=False)
    a4, gated, ungated = (res[k]["paper"] for k in res)
    for m in ("rmse_steady", "max_abs_error_steady", "rmse_transient", "chattering"):
        assert gated[m] == a4[m]
    assert ungated["rmse_steady"] != a4["rmse_steady"]
    assert ungated["rmse_transient"] == a4["rmse_transient"]  # nothing acts before 1.5 s
    summary = mod.report(res, [paper])
    assert summary["gated 0.001 N·m on J3"]["changed"] == []
    assert summary["ungated 0.001 N·m on J3"]["changed"] == ["paper"]


def test_report_counts_harm_among_the_episodes_a_residual_changed():
    from agents.suites import Episode

    mod = _load()
    eps = [Episode(n, seed=i) for i, n in enumerate("abc")]

    def m(steady, peak):
        return {"rmse_steady": [steady, 1.0, 1.0], "max_abs_error_steady": [peak, 1.0, 1.0],
                "terminated": False}

    results = {"A4": {"a": m(1.0, 1.0), "b": m(1.0, 1.0), "c": m(1.0, 1.0)},
               # a: unchanged; b: +4% (within the 5 % rule); c: +10 % on the peak
               "x": {"a": m(1.0, 1.0), "b": m(1.04, 1.0), "c": m(1.0, 1.1)}}
    row = mod.report(results, eps)["x"]
    assert row["changed"] == ["b", "c"]  # c's steady RMSE is A4's; its peak moved
    assert row["harm"]["harmed"] == ["c"] and row["harm"]["fraction"] == pytest.approx(1 / 3)
    assert row["harm_among_changed"] == 0.5
    assert row["better"] == []
    results["x"]["a"] = m(0.9, 1.0)  # 10 % better on a's steady RMSE
    assert mod.report(results, eps)["x"]["better"] == ["a"]


@pytest.mark.parametrize("argv, field", [
    (["--torques", "abc"], "--torques"),
    (["--torques", "0"], "--torques"),
    (["--torques", "1e-3,20"], "--torques"),
    (["--joint", "4"], "--joint"),
    (["--suite", "nope"], "--suite"),
    (["--duration", "1.0"], "--duration"),
    # Beyond the env's episode_length_s bound (1e5 s): refused here, not by a traceback
    # from the first episode's FaraAT2Env after the progress bar started.
    (["--duration", "1e9"], "--duration"),
    # The same torque twice, or two that print alike ("1e-06"), would be one candidate
    # label: the second run overwrites the first in the results.
    (["--torques", "1e-6,1e-6"], "--torques"),
    (["--torques", "1e-6,1.0000001e-6"], "--torques"),
    (["--sample", "0"], "--sample"),
    (["--sample", "100001"], "--sample"),
    (["--sample", "5", "--sample-seed", "-1"], "--sample-seed"),
    # Two sources of episodes: which one ran would be a guess.
    (["--sample", "5", "--suite", "test"], "--sample"),
])
def test_bad_input_is_one_line_exit_2_and_no_files(tmp_path, capsys, monkeypatch, argv, field):
    mod = _load()
    # Refused before any episode runs (an accepted input would otherwise run the suite).
    monkeypatch.setattr(mod, "run_suite", lambda *a, **k: pytest.fail("episodes were run"))
    out = tmp_path / "out"
    assert mod.main(argv + ["--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and field in err
    assert not out.exists()


@pytest.mark.parametrize("kind", ["file", "under_a_file"])
def test_an_unusable_out_folder_is_refused_before_any_episode(tmp_path, capsys, monkeypatch, kind):
    # Found by writing the results after every episode had run (minutes on the design
    # suite): an --out that is a file, or under one, must be refused first.
    mod = _load()
    ran = []
    monkeypatch.setattr(mod, "run_suite", lambda *a, **k: ran.append(1) or {})
    blocker = tmp_path / "blocker"
    blocker.write_text("")
    out = blocker if kind == "file" else blocker / "out"
    assert mod.main(["--suite", "paper", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--out" in err
    assert ran == []


def test_the_named_training_samples_are_sample_suites():
    from agents.suites import sample_suite, suite

    # train and design are two draws of the same sampler; a new seed is a new draw.
    assert [e.name for e in suite("train")] == [e.name for e in sample_suite(8, 7)]
    assert [e.name for e in suite("design")] == [e.name for e in sample_suite(40, 11)]
    assert [e.name for e in sample_suite(40, 23)] != [e.name for e in suite("design")]


def test_gate_open_keeps_exactly_the_episodes_a4_leaves_the_floors_on():
    pytest.importorskip("stable_baselines3")  # the block's floors are read through agents.train
    from agents.suites import Episode

    mod = _load()
    floor = np.asarray(mod.shipped_block().to_dict()["gate_floor"], float) * np.ones(3)
    eps = [Episode(n, seed=i) for i, n in enumerate("abcd")]
    inside = floor * 0.5
    a4 = {"a": {"max_abs_error_steady": inside.tolist()},
          "b": {"max_abs_error_steady": (inside + [0.0, 0.0, floor[2]]).tolist()},  # J3 1.5× its floor
          "c": {"max_abs_error_steady": floor.tolist()},  # at the floor: the gate is still shut
          "d": {"max_abs_error_steady": (inside + [floor[0], 0.0, 0.0]).tolist()}}
    assert [e.name for e in mod.gate_open(eps, a4)] == ["b", "d"]


def test_wilson_interval():
    mod = _load()
    z = 1.959963984540054
    # k = 0: the interval is [0, z²/(n + z²)] exactly (the score interval's closed form).
    lo, hi = mod.wilson(0, 20)
    assert lo == 0.0 and hi == pytest.approx(z * z / (20 + z * z), rel=1e-12)
    # Symmetric under k -> n - k; contains k/n.
    lo, hi = mod.wilson(14, 100)
    lo2, hi2 = mod.wilson(86, 100)
    assert (lo, hi) == pytest.approx((1 - hi2, 1 - lo2), rel=1e-12)
    assert lo < 0.14 < hi
    assert mod.wilson(0, 0) == (0.0, 1.0)  # no trial: nothing known


@pytest.mark.slow  # eight 3 s A4 episodes and the gated candidate on the gate-open ones: ~4 s
def test_a_gate_open_sample_runs_end_to_end(tmp_path):
    pytest.importorskip("stable_baselines3")
    import json

    from agents.suite_eval import run_suite
    from agents.suites import sample_suite

    mod = _load()
    out = tmp_path / "out"
    assert mod.main(["--sample", "4", "--sample-seed", "23", "--gate-open-only", "--gated-only",
                     "--torques", "1e-3", "--duration", "3", "--out", str(out)]) == 0
    stored = json.loads((out / "harm_floor.json").read_text())
    drawn = sample_suite(4, 23)
    assert stored["drawn"] == 4 and stored["gate_open_only"] is True
    kept = [e["name"] for e in stored["episodes"]]
    # The kept episodes are exactly the drawn ones A4 alone leaves the floors on (A4 rerun
    # here on all four); this draw has some of each, so the filter is tested both ways.
    a4 = run_suite(drawn, mod.candidates([], 3), 3.0, progress=False)["A4"]
    assert kept == [e.name for e in mod.gate_open(drawn, a4)] and 0 < len(kept) < 4
    assert list(stored["results"]) == ["A4", "gated 0.001 N·m on J3"]  # no ungated candidate
    assert stored["results"]["A4"] == json.loads(json.dumps({n: a4[n] for n in kept}))
    assert (out / "harm_floor.md").exists()
