"""The RL study: one trial (train, checkpoints at budgets, suite evaluation) and the grid on Ray Tune."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.study import DEFAULT_GRID, DESIGNS, Design, gather, grid_specs, run_trial  # noqa: E402
from agents.train import load_hyperparams  # noqa: E402

# A design small enough for a test: 2 envs × 0.5 s episodes (50 agent steps each, so the
# envs restart together every 100 steps: where off-policy checkpoints are taken), SAC
# learning from step 50.
TINY = {"tiny": Design("residual", "sac", (100, 200), 100, overrides=(
    "n_envs=2", "learning_starts=50", "batch_size=16", "env_kwargs.episode_length_s=0.5"), curve="tiny")}
STUDY = {"suite": "paper", "duration_s": 2.0}


def _trial(out: Path, design: str = "tiny", seed: int = 0) -> list[dict]:
    spec = grid_specs(((design, (seed,)),), TINY)[0]
    return run_trial({"trial": spec, "study": {**STUDY, "out": str(out)}})


def test_default_grid_covers_the_documented_designs():
    specs = grid_specs()
    names = [(s["design"], s["seed"]) for s in specs]
    assert len(names) == len(set(names))
    assert {d for d, _ in DEFAULT_GRID} == {"controllers", "residual", "pure_ppo", "pure_ppo_long",
                                            "pure_ppo_halfscale", "pure_ppo_term1e3", "pure_ppo_logerr",
                                            "pure_sac", "pure_ppo_normrew", "pure_ppo_normrew_long",
                                            "pure_ppo_normrew_16arms", "pure_ppo_normrew_halfscale",
                                            "pure_ppo_normrew_logerr", "pure_ppo_normrew_std"}
    assert [s for _, s in names if _ == "residual"] == [0, 1, 2, 3, 4]
    # The pure sweep varies what the residual's tuning varied: action scale, termination
    # penalty, reward, and the algorithm.
    pure = [DESIGNS[d] for d, _ in DEFAULT_GRID if d.startswith("pure")]
    assert {d.algo for d in pure} == {"ppo", "sac"}
    assert {o.split("=")[0] for d in pure for o in d.overrides} == {
        "env_kwargs.scale", "env_kwargs.termination_penalty", "env_kwargs.log_error_weight",
        "normalize.norm_reward", "n_envs", "policy_kwargs.log_std_init"}
    # The earlier pure PPO designs keep the unnormalised reward they were run with; the
    # reward-normalised ones (ppo.yml's pure default now) say so too.
    for name in ("pure_ppo", "pure_ppo_long", "pure_ppo_halfscale", "pure_ppo_term1e3", "pure_ppo_logerr"):
        assert "normalize.norm_reward=false" in DESIGNS[name].overrides
    assert load_hyperparams("ppo", "pure").normalize["norm_reward"] is True
    # pure PPO, both rewards: 5 seeds on one curve each (seed 0 is the long run), the long
    # runs at 10x the old 60k; the 16-arm run at 50x.
    for curve, long in (("pure PPO", "pure_ppo_long"), ("pure PPO, reward normalised", "pure_ppo_normrew_long")):
        assert sorted(s["seed"] for s in specs if s.get("curve") == curve) == [0, 1, 2, 3, 4]
        assert max(DESIGNS[long].budgets) >= 10 * 60_000
    assert max(DESIGNS["pure_ppo_normrew_16arms"].budgets) >= 50 * 60_000
    for d in DESIGNS.values():  # budgets on a log scale, ascending, within the run
        assert list(d.budgets) == sorted(set(d.budgets)) and len(d.budgets) >= 2
    with pytest.raises(ValueError, match="unknown design 'nope'"):
        grid_specs((("nope", (0,)),))


def test_grid_holds_the_after_study_pure_design_with_the_residuals_initial_std():
    """``pure_ppo_std`` (added after the study, docs/rl_results.md): pure PPO exactly as
    ppo.yml's pure block but for the residual PPO's ``log_std_init``; not in the default grid."""
    from agents.train import load_hyperparams

    d = DESIGNS["pure_ppo_std"]
    assert "pure_ppo_std" not in {n for n, _ in DEFAULT_GRID}
    assert (d.mode, d.algo, d.scenario) == ("pure", "ppo", DESIGNS["pure_ppo"].scenario)
    # ... as the pure block was when it ran: rewards not normalised (the block's default since).
    assert d.overrides == ("policy_kwargs.log_std_init=-2.0", "normalize.norm_reward=false")
    assert list(d.budgets) == sorted(set(d.budgets)) and max(d.budgets) >= 200_000
    spec = grid_specs((("pure_ppo_std", (0, 1)),))
    assert [s["seed"] for s in spec] == [0, 1]
    cfg = load_hyperparams("ppo", "pure", overrides=list(d.overrides))
    default = load_hyperparams("ppo", "pure")
    residual = load_hyperparams("ppo", "residual")
    # The one factor: the residual's initial std; everything else is the default pure block.
    assert cfg.algo_kwargs["policy_kwargs"]["log_std_init"] == residual.algo_kwargs["policy_kwargs"]["log_std_init"] == -2.0
    assert "log_std_init" not in default.algo_kwargs["policy_kwargs"]
    strip = lambda c: {**c.algo_kwargs, "policy_kwargs": {k: v for k, v in c.algo_kwargs["policy_kwargs"].items()
                                                           if k != "log_std_init"}}
    assert strip(cfg) == strip(default) and cfg.env_kwargs == default.env_kwargs and cfg.n_envs == default.n_envs


def test_trial_reports_each_budget_and_a_rerun_repeats_nothing(tmp_path):
    first = _trial(tmp_path)
    assert [r["budget"] for r in first] == [100, 200]
    run = tmp_path / "runs" / "tiny_0"
    for b in (100, 200):
        cfg = json.loads((run / f"budget_{b}" / "config.json").read_text())
        assert cfg["timesteps"] == b and (run / f"budget_{b}" / "model.zip").is_file()
    evals = sorted((tmp_path / "evals" / "paper_2s").glob("*.json"))
    assert [p.name for p in evals] == ["A4.json", "tiny_0_100.json", "tiny_0_200.json"]
    stamps = {p: p.stat().st_mtime_ns for p in [run / "model.zip", *evals]}
    second = _trial(tmp_path)
    assert second == first
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps  # nothing trained or evaluated again


@pytest.mark.slow  # measured 2.9 s and 5.4 s in two runs on the shared 2-core machine
def test_a_killed_run_resumes_from_its_checkpoints(tmp_path):
    import shutil

    _trial(tmp_path)
    run = tmp_path / "runs" / "tiny_0"
    assert (run / "checkpoints" / "step_000000000100").is_dir()
    # As if killed after the 100-step checkpoint: no final model, no later checkpoint or agent.
    (run / "model.zip").unlink()
    for later in (run / "checkpoints").glob("step_*"):
        if later.name != "step_000000000100":
            shutil.rmtree(later)
    shutil.rmtree(run / "budget_200")
    res = _trial(tmp_path)
    assert [r["budget"] for r in res] == [100, 200]
    assert json.loads((run / "timing.json").read_text())["resumed"] is True
    assert (run / "budget_200" / "model.zip").is_file() and (run / "model.zip").is_file()


def test_gather_writes_tables_and_curves(tmp_path):
    _trial(tmp_path)
    g = gather(tmp_path, "paper", 2.0)
    md = (tmp_path / "summary.md").read_text()
    assert "| tiny | 100 | 1 |" in md and "| tiny | 200 | 1 |" in md
    # The per-run table: each run once, at its largest budget.
    per_run = md.split("## Per run at its largest budget")[1]
    assert "| tiny_0 | 200 | " in per_run and "| tiny_0 | 100 | " not in per_run
    assert (tmp_path / "summary.json").is_file()
    pytest.importorskip("matplotlib")
    assert (tmp_path / "learning_curves.png").stat().st_size > 1000
    assert {r["budget"] for r in g["rows"]} == {100, 200}


def test_gather_without_results_is_refused(tmp_path):
    with pytest.raises(ValueError, match="no A4 results"):
        gather(tmp_path, "paper", 2.0)


@pytest.mark.slow  # measured 2.5 s and 6.0 s in two runs on the shared 2-core machine
def test_study_script_refuses_bad_input_before_ray_starts(tmp_path):
    script = Path(__file__).resolve().parents[2] / "scripts" / "rl_study.py"
    for args, word in ((["--designs", "nope"], "nope"), (["--suite", "nope"], "nope"),
                       (["--duration", "1.0"], "duration")):
        r = subprocess.run([sys.executable, str(script), "--out", str(tmp_path / "o"), *args],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and word in r.stderr, (args, r.stderr)
    assert not (tmp_path / "o").exists()


@pytest.mark.integration  # Ray Tune end to end
def test_two_trial_grid_on_ray_tune_end_to_end_and_restored(tmp_path):
    pytest.importorskip("ray.tune")
    from agents.study import run_study

    grid = (("controllers", (0,)), ("tiny", (0,)))
    run_study(tmp_path, grid, designs=TINY, suite_name="paper", duration_s=2.0, cpus=2)
    assert (tmp_path / "tune" / "rl_study").is_dir()  # Tune's own experiment state
    md = (tmp_path / "summary.md").read_text()
    assert "| tiny | 200 | 1 |" in md and "| A1 |" in md
    model = tmp_path / "runs" / "tiny_0" / "model.zip"
    stamp = model.stat().st_mtime_ns
    # Run again: Tune restores the finished experiment, nothing is trained again.
    run_study(tmp_path, grid, designs=TINY, suite_name="paper", duration_s=2.0, cpus=2)
    assert model.stat().st_mtime_ns == stamp


def test_per_run_table_reports_each_hard_episode_on_a4s_worst_joint():
    from agents.study import _per_seed_table
    from agents.suites import suite

    episodes = suite("test")

    def ep(steady):
        return {"rmse_transient": [1.0] * 3, "rmse_steady": steady, "max_abs_error_steady": steady,
                "chattering": [1.0] * 3, "terminated": False}

    base = {e.name: ep([1.0, 1.0, 4.0]) for e in episodes}  # joint 3 is A4's worst everywhere
    agent = {n: dict(r) for n, r in base.items()}
    agent["payload10_paper"] = ep([1.0, 1.0, 2.0])            # joint 3 halved: −50%
    agent["disturbance2_random"] = ep([1.5, 1.0, 4.0])        # joint 1 +50%: harm, 0% on joint 3
    rows = [{"design": "d", "seed": 3, "budget": b, "results": agent if b == 20 else base} for b in (10, 20)]
    line = next(x for x in _per_seed_table(rows, base, episodes) if x.startswith("| d_3 "))
    cells = [c.strip() for c in line.strip("|").split("|")]
    hard = [e.name for e in episodes if e.hard]
    assert cells[:4] == ["d_3", "20", "8%", "disturbance2_random +50%"]
    assert dict(zip(hard, cells[4:])) == {n: ("-50%" if n == "payload10_paper" else "+0%") for n in hard}


def test_a_diverged_value_is_drawn_above_every_finite_one():
    from agents.study import _diverged_at

    curves = {("pure", 1): [{"k": 5e6}, {"k": np.inf}], ("res", 1): [{"k": -0.2}, {}]}
    assert _diverged_at(curves, "k") == 5e7          # a decade above the largest finite ratio
    assert _diverged_at({("res", 1): [{"k": 0.3}]}, "k") == 10.0  # never below +1000%


def test_every_learning_curve_has_its_own_colour_and_marker(tmp_path, monkeypatch):
    # The documented figure has more curves than matplotlib's 10-colour default cycle.
    pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt

    from agents.study import _plot_curves

    figures = []
    monkeypatch.setattr(plt, "close", figures.append)
    curves = {(f"curve {i}", b): [{"harm": 0.1 * i, "hard_rel_steady_worst_joint": 0.0,
                                   "easy_rel_steady_worst_joint": 0.0}] for i in range(20) for b in (10, 100)}
    _plot_curves(curves, tmp_path / "c.png")
    (fig,) = figures
    lines = fig.axes[0].get_lines()
    assert len(lines) == 20
    assert len({(tuple(np.round(plt.matplotlib.colors.to_rgba(l.get_color()), 6)), l.get_marker())
                for l in lines}) == 20
    assert len({tuple(np.round(plt.matplotlib.colors.to_rgba(l.get_color()), 6)) for l in lines[:10]}) == 10
