"""The reproduction report's numbers are the stored results', and those are this code's.

docs/reproduction_results.json (default plant) and docs/reproduction_results_as_printed.json
are results.json of ``fara-gym reproduce`` (regenerate: see docs/reproduction.md), made on
one CPU; docs/data/cross_cpu.json holds the same reproduction computed as four other CPUs
would (scripts/cross_cpu.py). The checks:
1. a fresh 2 s reproduction (the shortest reproduce allows; the 0–1.5 s metric of a 2 s run
   uses the same samples as that of a 30 s run) gives the stored transient RMSE of A1–A4
   within the spread measured across CPUs, so the stored file is this code's output;
2. every number the report's text quotes is recomputed from the stored file and must
   appear in the report as written, and every table row of the stored results must be in
   the report verbatim, printed to the digits on which every CPU target agrees: each
   target's results give the same rows and the same quoted numbers;
3. the stored runs' configs are the ones the reproduction builds today (a changed
   default, such as A4's ρ_res, makes the stored steady state stale).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fara_app.report import reproducible_digits, spread_markdown, tables_markdown
from fara_app.reproduce import reproduce
from fara_gym.plants import DEFAULT_PLANT
from recorded import assert_recorded

DOCS = Path(__file__).resolve().parents[2] / "docs"
STORED = {DEFAULT_PLANT: DOCS / "reproduction_results.json",
          "as_printed": DOCS / "reproduction_results_as_printed.json"}
CROSS_CPU = DOCS / "data" / "cross_cpu.json"
REPORT = DOCS / "reproduction.md"
METHODS = ("A1", "A2", "A3", "A4")


def _stored(plant: str) -> dict:
    return json.loads(STORED[plant].read_text())


def _targets(plant: str) -> dict[str, dict]:
    """The stored results (their own CPU) and each CPU target's (the same runs' numbers,
    with the stored file's config and wall time), by name."""
    stored = _stored(plant)
    frame = {k: stored[k] for k in ("config", "wall_time_s")}
    return {"stored": stored, **{name: {**frame, **runs} for name, runs in
                                 json.loads(CROSS_CPU.read_text())["runs"][plant].items()}}


def _digits(plant: str) -> dict[str, list[int]]:
    return reproducible_digits(list(_targets(plant).values()))


def _m(res: dict, name: str, key: str) -> np.ndarray:
    return np.asarray(res["example2"]["methods"][name][key])


def _spread(plant: str, name: str, key: str) -> float:
    """The largest relative difference of ``key`` between any two CPU targets."""
    values = np.array([_m(t, name, key) for t in _targets(plant).values()])
    return float(np.max((values.max(axis=0) - values.min(axis=0)) / np.abs(values).min(axis=0)))


@pytest.mark.parametrize("plant", sorted(STORED))
def test_stored_results_are_this_codes_output(tmp_path, plant):
    stored = _stored(plant)
    assert stored["config"]["plant"] == plant
    fresh = reproduce(tmp_path, duration_s=2.0, experiments=("example2",), jobs=1,
                      figures=False, plant=plant)
    assert fresh["config"]["plant"] == plant
    for m in METHODS:
        # An unseen CPU moves the same last bits as the measured targets do; 10x their
        # largest spread, and never below the numpy backend's rounding (1e-12).
        rtol = max(10 * _spread(plant, m, "rmse_transient"), 1e-12)
        assert_recorded(_m(fresh, m, "rmse_transient"), _m(stored, m, "rmse_transient"),
                        rtol=rtol, err_msg=m,
                        why=f"10x the spread across CPU targets ({rtol / 10:.1e} relative)")


SENS = DOCS / "plant_identification" / "sensitivity.json"
FULL = DOCS / "plant_identification" / "identified_full.json"
STUDY = DOCS / "plant_identification" / "plant_identification.json"
PAPER_TR = {"A1": [5.56e-2, 1.07e-1, 4.12e-2], "A2": [6.72e-2, 1.29e-1, 4.59e-2],
            "A3": [6.53e-2, 1.15e-1, 4.56e-2], "A4": [5.55e-2, 1.08e-1, 4.34e-2]}
PAPER_SS = {"A2": [1.34e-5, 9.67e-5, 7.17e-4], "A3": [5.36e-4, 7.47e-4, 7.37e-4], "A4": [1.43e-7, 9.5e-8, 1.09e-6]}
PAPER_CH = {"A3": [1.19e3, 1.62e3, 3.16e2], "A4": [9.96e3, 4.28e3, 6.99e3]}


def _g(x: float, digits: int = 2) -> str:
    """A number as the report writes it in prose: ``digits`` significant, "1.3e6" style."""
    s = f"{x:.{digits - 1}e}" if abs(x) < 1e-2 or abs(x) >= 1e3 else f"{x:.{digits}g}"
    if "e" in s:
        mant, exp = s.split("e")
        s = f"{mant}e{int(exp)}"
    return s


def _rng(xs, digits: int = 2) -> str:
    return f"{_g(min(xs), digits)}–{_g(max(xs), digits)}"


def quoted_numbers(res: dict, ap: dict) -> dict[str, str]:
    """Every number the report's text quotes, formatted as the text writes it."""
    from controllers import AFxTSMCConfig

    ss = {m: _m(res, m, "rmse_steady") for m in METHODS}
    tr = {m: _m(res, m, "rmse_transient") for m in METHODS}
    ch = {m: _m(res, m, "chattering") for m in METHODS}
    others = np.min([ss[m] for m in METHODS[:3]], axis=0)
    ratio = others / ss["A4"]
    obs = res["example1"]["observers"]
    sens = json.loads(SENS.read_text())
    rows = {r["rho_res"]: r for r in sens["rho_res"]}
    rho = AFxTSMCConfig().rho_res
    ch_paper = {k: np.asarray(r["chattering"]) / np.array(PAPER_CH["A4"]) for k, r in rows.items()}
    theta = rows[rho]["theta_max_at"]
    full = json.loads(FULL.read_text())
    printed = next(r for r in json.loads(STUDY.read_text())["stage5"] if r["flips"] == [])["record"]
    ss_ap, tr_ap = _m(ap, "A4", "rmse_steady"), {m: _m(ap, m, "rmse_transient") for m in METHODS}
    err_ap = {m: _m(ap, m, "max_abs_error_steady") for m in ("A1", "A2")}
    err_d = {m: _m(res, m, "max_abs_error_steady") for m in ("A1", "A2")}
    a4_tr = np.array([r["rmse_transient"] for r in rows.values()])
    # the sentence says "less than 1e-5": checked here, quoted below as written
    assert np.max(np.abs(a4_tr / a4_tr[0] - 1)) < 1e-5
    j2 = min(rows.values(), key=lambda r: r["rmse_steady"][1])
    out = {
        "rho_res default": f"A4's ρ_res = {_g(rho, 1)}, chosen",
        "bars rho_res": f"Table 1's gains, ρ_res = {_g(rho, 1)})",
        "sweep size": f"on a sweep of {len(rows)}\nvalues from 1e-3 to 1e-9",
        "A4 steady": ", ".join(f"{x:.3g}" for x in ss["A4"]),
        "A4 J3 margin": f"joint 3 is {100 * (1 - ss['A4'][2] / 1e-6):.1f}% below the bar",
        "A4 J3 at 5e-7": f"at ρ_res = 5e-7 it is {_g(rows[5e-7]['rmse_steady'][2], 3)}",
        "chattering margin": f"sits {100 * (1 - ch_paper[rho].max() / 2):.1f}% inside the rule's chattering bound",
        "A4 lowest by": "/".join(f"{x:.0f}" for x in ratio) + "× below the next best (A2)",
        "A1/A2 chatter over A4": f"{np.min(np.minimum(ch['A1'], ch['A2']) / ch['A4']):.0f}×",
        "transient ratio A4": ", ".join(f"{x:.2f}" for x in tr["A4"] / np.array(PAPER_TR["A4"])),
        "A1 transient ratio": ", ".join(f"{x:.1f}" for x in tr["A1"] / np.array(PAPER_TR["A1"])),
        "A2 transient ratio": ", ".join(f"{x:.1f}" for x in tr["A2"] / np.array(PAPER_TR["A2"])),
        "observer3 settling": ", ".join(f"{x:.2f}" for x in obs["observer3"]["settling_time_s"]),
        "observer1 settling": ", ".join(f"{x:.2f}" for x in obs["observer1"]["settling_time_s"]),
        "observer2 settling": ", ".join(f"{x:.2f}" for x in obs["observer2"]["settling_time_s"]),
        "J2 transient vs e2(0)": f"0.1 rad on the printed reading, {tr['A4'][1]:.3f} at 0.5 rad",
        "J2 transient printed": f"A4:\n{tr_ap['A4'][1]:.3f} rad at",
        "paper A4 J2 transient": f"the paper's {PAPER_TR['A4'][1]:.3f} needs",
        "observer RMS after 1 s": "{:.3f}–{:.3f}".format(
            min(min(o["rms_rest"]) for o in obs.values()), max(max(o["rms_rest"]) for o in obs.values())),
        "D after 1 s": "{:.1f}, {:.1f} and {:.1f} rad/s²".format(*full["max_abs_D_after_1s"]),
        "A4 below A1 in the transient": ", ".join(
            f"{x:.1g}%" for x in 100 * (1 - tr["A4"] / tr["A1"])[:2]) + f" and {100 * (1 - tr['A4'][2] / tr['A1'][2]):.1g}%",
        "A3 steady": ", ".join(f"{x:.2g}" for x in ss["A3"]),
        "chattering A1/A2": f"Σ\\|Δτ\\| is {_rng(np.r_[ch['A1'], ch['A2']])} N·m for A1 and A2",
        "chattering A3": f"{min(ch['A3']):.3g}–{_g(max(ch['A3']))} for A3",
        "chattering A4": f"{_rng(ch['A4'])} for A4",
        "theta": f"from 0.1 to {theta['1']:.2f} rad/s² within 1 s, decays to {theta['5']:.2g} by 5 s and then "
                 f"stays between {_g(min(theta[k] for k in ('10', '20', '30')))} and "
                 f"{_g(max(theta[k] for k in ('10', '20', '30')))} (at 10, 20 and 30 s)",
        "A3_paper J3 steady": f"{res['variants']['A3_paper']['rmse_steady'][2]:.1g} rad",
        "A3_paper J3 chattering": f"{res['variants']['A3_paper']['chattering'][2]:.2g} N·m",
        "J2 transient range": f"ours {_rng([tr[m][1] for m in METHODS])} rad vs the paper's "
                              f"{min(PAPER_TR[m][1] for m in METHODS):.3f}–{max(PAPER_TR[m][1] for m in METHODS):.3f}, "
                              f"{_rng([tr[m][1] / PAPER_TR[m][1] for m in METHODS])}×",
        "printed J2 transient 4x below": f"gives {1 / np.mean([tr_ap[m][1] / PAPER_TR[m][1] for m in METHODS]):.0f}× less",
        "A4 J2 over paper": f"({_g(ss['A4'][1], 3)} vs 9.5e-8, {ss['A4'][1] / PAPER_SS['A4'][1]:.1f}×)",
        "1e-7 J2": f"1e-7 gives {_g(rows[1e-7]['rmse_steady'][1], 3)} at {ch_paper[1e-7].max():.2f}×",
        "lowest J2 of sweep": f"the lowest joint-2 RMSE of\nthe sweep, {_g(j2['rmse_steady'][1], 3)} at ρ_res = "
                              f"{_g(j2['rho_res'], 1)}, chatters {ch_paper[j2['rho_res']].max():.2f}×",
        "theta at 1e-3": f"~{rows[1e-3]['theta_max_at']['30']:.0e} by 30 s",
        "J2 at 1e-3": f"held joint 2 at {_g(rows[1e-3]['rmse_steady'][1])} on the old\ndefault",
        "A3 steady range": f"ours {_rng(ss['A3'])} rad vs {_rng(PAPER_SS['A3'])}",
        "A2 J1": f"({_g(ss['A2'][0])} vs {_g(PAPER_SS['A2'][0])}, {ss['A2'][0] / PAPER_SS['A2'][0]:.1f}×)",
        "A3/A4 J1 chattering": f"({ch['A3'][0] / PAPER_CH['A3'][0]:.2g}× and {ch['A4'][0] / PAPER_CH['A4'][0]:.2g}× the "
                               f"paper's; A4 also {ch['A4'][2] / PAPER_CH['A4'][2]:.2g}× on joint 3)",
        # the printed reading
        "printed rho_res": f"(ρ_res = {_g(ap['example2']['methods']['A4']['config']['rho_res'], 1)}; rerun with\nit)",
        "printed D3": f"|D3| reaches {printed['max_abs_D_after_1s'][2]:.1f} rad/s² after 1 s",
        "printed Ddot3": f"|Ḋ3| {printed['max_abs_Ddot_after_1s'][2]:.1f} rad/s³",
        "printed A1/A2 J3 error": f"{_g(err_ap['A1'][2])} and {_g(err_ap['A2'][2])} rad, against "
                                  f"{_g(err_d['A1'][2])} and {_g(err_d['A2'][2])} on the default plant",
        "printed observer3 J3": f"settles on joint 3 only at {ap['example1']['observers']['observer3']['settling_time_s'][2]:.1f} s of 30",
        "printed A4 steady": ", ".join(f"{x:.3g}" for x in ss_ap),
    }
    return out


def test_report_quotes_the_stored_numbers():
    res, ap = _stored(DEFAULT_PLANT), _stored("as_printed")
    flat = lambda x: " ".join(x.split())  # noqa: E731  (line breaks of the Markdown source don't matter)
    text = flat(REPORT.read_text())
    missing = {name: value for name, value in quoted_numbers(res, ap).items() if flat(value) not in text}
    assert not missing, f"the report should say: {missing}"


def test_stored_results_were_made_with_todays_defaults():
    # A changed default (ρ_res moved twice in issue 11) makes the stored files stale even
    # where the 2 s check above cannot see it (the steady state): every stored run's config
    # must be what the reproduction builds today.
    from fara_app.reproduce import RUNS, _config_record, _policy
    from fara_gym.env import FaraAT2Env

    for plant in STORED:
        stored = _stored(plant)
        env = FaraAT2Env(plant=plant)
        try:
            for name in ("A1", "A2", "A3", "A4"):
                assert stored["example2"]["methods"][name]["config"] == _config_record(_policy(name, env)), (plant, name)
            for name in ("A3_paper", "A4_fast_observer"):
                assert stored["variants"][name]["config"] == _config_record(_policy(name, env)), (plant, name)
        finally:
            env.close()
    # and the sweep's run at the default ρ_res is the stored reproduction's A4, number for number
    sens = {r["rho_res"]: r for r in json.loads(SENS.read_text())["rho_res"]}
    from controllers import AFxTSMCConfig

    a4 = _stored(DEFAULT_PLANT)["example2"]["methods"]["A4"]
    assert sens[AFxTSMCConfig().rho_res]["rmse_steady"] == a4["rmse_steady"]
    assert sens[AFxTSMCConfig().rho_res]["chattering"] == a4["chattering"]


README = DOCS.parent / "README.md"


@pytest.mark.parametrize("target", ["stored", *json.loads(CROSS_CPU.read_text())["runs"][DEFAULT_PLANT]])
def test_readme_reproduction_section_is_the_stored_results(target):
    # The README's reproduction section: its Example 2 table rows and the numbers of the
    # paragraph under them, from the same stored file as the report, and the same from
    # every CPU target's numbers.
    res, ap = _targets(DEFAULT_PLANT)[target], _targets("as_printed")[target]
    text = README.read_text()
    section = text[text.index("## Reproduction of the paper"):text.index("## RL agents")]
    rows = [line for line in tables_markdown(res, _digits(DEFAULT_PLANT)).split("## Variants")[0].splitlines()
            if line.startswith("| A") and line.split(" | ")[0] in ("| A1", "| A2", "| A3", "| A4")]
    assert len(rows) == 16 and sum(r in section for r in rows) == 12  # Tables 2 (both) and 3; not overshoot
    q = quoted_numbers(res, ap)
    tr = np.array([_m(res, m, "rmse_transient")[1] / PAPER_TR[m][1] for m in ("A1", "A2", "A4")])
    flat = " ".join(section.split())
    for quoted in (q["A4 lowest by"].split("×")[0] + "× below the next best, A2", q["A4 steady"] + " rad",
                   q["A4 J3 margin"].replace("joint 3 is ", "").replace(" the bar", " it"),
                   q["chattering margin"].replace("sits ", "").replace("the rule's", "that rule's"),
                   f"at least {q['A1/A2 chatter over A4']} more than A4",
                   f"settles on every joint ({q['observer3 settling']} s)",
                   f"{tr.min():.1f}–{tr.max():.1f}× the paper's for A1, A2 and A4"):
        assert quoted in flat, quoted
    from controllers import AFxTSMCConfig

    assert f"ρ_res = {_g(AFxTSMCConfig().rho_res, 1)} (by the rule" in text
    # the A3 row of the controllers table: W̄ = 4 on both readings
    assert ap["variants"]["A3_paper"]["terminated"] and not res["variants"]["A3_paper"]["terminated"]
    assert (f"leaves {res['variants']['A3_paper']['rmse_steady'][2]:.1g} rad of joint-3 error on the default "
            f"plant and diverges at {ap['variants']['A3_paper']['simulated_s']:.0f} s on the printed one") in text


def test_report_inertia_numbers_are_the_models():
    # 2λ_min(W) at p(0) and along the reference, and λ_max(W), quoted in the claims table
    # and the A3 paragraph: the plant's own W(q) [kg·m²] on the 30 s reference at dt.
    from fara_gym.env import FaraAT2Env

    env = FaraAT2Env()
    try:
        q = env.reference.position(np.arange(0.0, 30.0, env.dt))
        ev = np.linalg.eigvalsh(env.model.mass_matrix(q))
        ev0 = np.linalg.eigvalsh(env.model.mass_matrix(np.asarray(env.initial_position)))
    finally:
        env.close()
    env = FaraAT2Env(plant="as_printed")
    try:
        q = env.reference.position(np.arange(0.0, 30.0, env.dt))
        ev_ap = np.linalg.eigvalsh(env.model.mass_matrix(q))
    finally:
        env.close()
    text = REPORT.read_text()
    for quoted in (f"2λ_min(W) is {2 * ev0[0]:.1f} at p(0) and {2 * ev[:, 0].min():.1f} along the reference",
                   f"λ_max(W) up to {ev[:, -1].max():.1f} kg·m²"):
        assert quoted in text, quoted
    assert (f"along the reference is {2 * ev[:, 0].min():.1f} on the default plant and "
            f"{2 * ev_ap[:, 0].min():.1f} on the printed reading") in README.read_text()


def test_report_claims_hold_on_the_stored_results():
    # The "holds?" columns of the report's two tables, recomputed.
    res = _stored(DEFAULT_PLANT)
    ss = np.array([_m(res, m, "rmse_steady") for m in METHODS])
    ch = np.array([_m(res, m, "chattering") for m in METHODS])
    tr = np.array([_m(res, m, "rmse_transient") for m in METHODS])
    obs = res["example1"]["observers"]
    assert np.all(ss[3] <= 1e-6), ss[3]  # the bar, every joint
    assert np.all(ss[3] == ss.min(axis=0))  # A4 the lowest on every joint ...
    assert np.all(ss[:3].min(axis=0) >= 100 * ss[3])  # ... by two orders
    assert np.all(np.minimum(ch[0], ch[1]) >= 100 * ch[3])  # A1/A2 chatter ≥ 100× A4
    assert np.all(ch[2] == ch.min(axis=0))  # A3 the smoothest
    assert np.all(ss[2] == ss.max(axis=0))  # A3 the highest steady state on all joints
    assert all(obs["observer3"]["settled"])  # Observer 3 settles on every joint
    t1, t2, t3 = (np.asarray(obs[o]["settling_time_s"]) for o in ("observer1", "observer2", "observer3"))
    assert np.all(t3 < t1) and np.all(t2 < t3)  # 3 beats 1 everywhere, 2 beats 3
    assert np.all(np.sort(tr, axis=0)[:2] == np.sort(tr[[0, 3]], axis=0))  # A1, A4 the two best
    assert np.all(tr[2] == tr.max(axis=0))  # A3 slowest
    assert np.all(tr[3] <= tr[0])  # A4 ≤ A1
    paper_tr = np.array([PAPER_TR[m] for m in ("A1", "A2", "A4")])
    within = np.abs(np.log(tr[[0, 1, 3]] / paper_tr)) <= np.log(1.3)
    assert np.all(within[:, [0, 2]]) and not np.any(within[:, 1])  # J1, J3 yes; J2 no
    assert not res["variants"]["A3_paper"]["terminated"]
    # the printed reading: the bars the report says fail there do fail
    ap = _stored("as_printed")
    ss_ap = np.array([_m(ap, m, "rmse_steady") for m in METHODS])
    assert ss_ap[3, 2] > 1e-6 and ss_ap[:3, 2].min() < 100 * ss_ap[3, 2]
    assert ap["example1"]["observers"]["observer3"]["settling_time_s"][2] > 20  # "only at 25.7 s of 30"


def _rows(results: dict, digits: dict) -> list[str]:
    return [line for line in tables_markdown(results, digits).splitlines()
            if line.startswith("| ") and not line.startswith("| method") and not line.startswith("| observer |")]


@pytest.mark.parametrize("plant", sorted(STORED))
def test_report_tables_are_the_stored_tables(plant):
    text = REPORT.read_text()
    rows = _rows(_stored(plant), _digits(plant))
    missing = [r for r in rows if r not in text]
    assert not missing, missing[:3]


@pytest.mark.parametrize("plant", sorted(STORED))
def test_report_tables_print_the_same_on_every_cpu_target(plant):
    digits = _digits(plant)
    rows = {name: _rows(res, digits) for name, res in _targets(plant).items()}
    assert len(rows) == 5
    for name, got in rows.items():
        assert got == rows["stored"], (name, [r for r in got if r not in rows["stored"]][:2])


@pytest.mark.parametrize("plant", sorted(STORED))
def test_report_shows_the_spread_across_cpu_targets(plant):
    assert spread_markdown(list(_targets(plant).values())) in REPORT.read_text()


def test_quoted_numbers_are_the_same_on_every_cpu_target():
    default, printed = _targets(DEFAULT_PLANT), _targets("as_printed")
    quoted = quoted_numbers(default["stored"], printed["stored"])
    for name in default:
        got = quoted_numbers(default[name], printed[name])
        assert got == quoted, (name, {k: v for k, v in got.items() if quoted[k] != v})
