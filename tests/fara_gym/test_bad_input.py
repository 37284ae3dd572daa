"""Every public entry point rejects bad input with a clear error, before any work starts.

One table: (case id, call, expected message fragment). Library calls must raise
``ValueError``; CLI calls must exit non-zero with the message on stderr and no traceback.
"""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

import controllers as C
from fara_app.cli import main
from fara_gym.env import FaraAT2Env
from fara_gym.model import ArmParameters, RobotModel

LIBRARY_CASES = [
    # environment options
    ("env reference", lambda: FaraAT2Env(reference="spiral"), "reference"),
    ("env derivatives", lambda: FaraAT2Env(reference_derivatives="spline"), "reference_derivatives"),
    ("env initial nan", lambda: FaraAT2Env(initial_position=[np.nan, 0, 0]), "initial_position"),
    ("env initial shape", lambda: FaraAT2Env(initial_position=[0, 0]), "initial_position"),
    ("env noise negative", lambda: FaraAT2Env(initial_position_noise=-0.1), "initial_position_noise"),
    ("env disturbance scale", lambda: FaraAT2Env(disturbance_scale=-1), "disturbance_scale"),
    ("env mismatch 1", lambda: FaraAT2Env(mismatch=1.0), "mismatch"),
    ("env mismatch negative", lambda: FaraAT2Env(mismatch=-0.1), "mismatch"),
    ("env mismatch string", lambda: FaraAT2Env(mismatch="lots"), "mismatch"),
    ("env payload negative", lambda: FaraAT2Env(payload_mass=-1), "payload_mass"),
    ("env torque zero", lambda: FaraAT2Env(torque_limit=0), "torque_limit"),
    ("env torque inf", lambda: FaraAT2Env(torque_limit=np.inf), "torque_limit"),
    ("env episode zero", lambda: FaraAT2Env(episode_length_s=0), "episode_length_s"),
    ("env weight negative", lambda: FaraAT2Env(w_pos=-1), "w_pos"),
    ("env max velocity", lambda: FaraAT2Env(max_velocity=0), "max_velocity"),
    ("env render mode", lambda: FaraAT2Env(render_mode="vr"), "render_mode"),
    # strict types (issue 17): a bool is a bool, a number is not a string
    ("env disturbance 'no'", lambda: FaraAT2Env(disturbance="no"), "disturbance must be True or False"),
    ("env disturbance 'False'", lambda: FaraAT2Env(disturbance="False"), "disturbance must be True or False"),
    ("env disturbance nan", lambda: FaraAT2Env(disturbance=np.nan), "disturbance must be True or False"),
    ("env disturbance list", lambda: FaraAT2Env(disturbance=[0, 0, 0]), "disturbance must be True or False"),
    ("env disturbance 1", lambda: FaraAT2Env(disturbance=1), "disturbance must be True or False"),
    ("env friction 'none'", lambda: FaraAT2Env(friction="none"), "friction must be True or False"),
    ("env friction None", lambda: FaraAT2Env(friction=None), "friction must be True or False"),
    ("env initial text", lambda: FaraAT2Env(initial_position="abc"), "initial_position must be a number"),
    ("env initial numeric text", lambda: FaraAT2Env(initial_position=["0.1", 0, 0]), "initial_position"),
    ("env initial bools", lambda: FaraAT2Env(initial_position=[True, False, True]), "initial_position"),
    ("env mismatch numeric text", lambda: FaraAT2Env(mismatch="0.1"), "mismatch must be a number"),
    ("env mismatch bool", lambda: FaraAT2Env(mismatch=True), "mismatch must be a number"),
    ("env payload text", lambda: FaraAT2Env(payload_mass="10"), "payload_mass"),
    ("env torque dict", lambda: FaraAT2Env(torque_limit={"a": 1}), "torque_limit"),
    # physical ranges and cross-field checks
    ("env initial far", lambda: FaraAT2Env(initial_position=[100, 0, 0]), "within max_position"),
    ("env bound below start", lambda: FaraAT2Env(max_position=0.1), "within max_position"),
    ("env noise beyond bound", lambda: FaraAT2Env(max_position=0.3, initial_position_noise=0.2),
     "within max_position"),
    ("env torque 1e308", lambda: FaraAT2Env(torque_limit=1e308), "torque_limit"),
    ("env torque one huge", lambda: FaraAT2Env(torque_limit=[1000, 1e9, 1000]), "torque_limit"),
    ("env weight huge", lambda: FaraAT2Env(w_rate=1e300), "w_rate"),
    ("env disturbance scale huge", lambda: FaraAT2Env(disturbance_scale=1e6), "disturbance_scale"),
    ("env episode beyond time bound", lambda: FaraAT2Env(episode_length_s=1e9), "episode_length_s"),
    ("env max position huge", lambda: FaraAT2Env(max_position=1e9), "max_position"),
    # reset options: the documented key, validated, or a refusal; never ignored
    ("reset unknown option", lambda: FaraAT2Env().reset(options={"reference": "random"}), "unknown key"),
    ("reset options not a dict", lambda: FaraAT2Env().reset(options=[1, 2]), "reset options must be a mapping"),
    ("reset start far", lambda: FaraAT2Env().reset(options={"initial_position": [9, 0, 0]}), "within max_position"),
    ("reset start text", lambda: FaraAT2Env().reset(options={"initial_position": "zero"}), "initial_position"),
    # model
    ("model scale zero", lambda: RobotModel(scale=0.0), "scale"),
    ("model scaled nan", lambda: RobotModel().scaled(np.nan), "factor"),
    ("params mass", lambda: replace(ArmParameters.from_urdf(), mass=np.array([1.0, -1.0, 1.0])), "mass"),
    ("params payload", lambda: ArmParameters.from_urdf().with_payload(-2.0), "payload"),
    # controller configs
    ("A1 omega 1", lambda: C.FTSMCConfig(omega1=1.0), "omega1"),
    ("A1 gain negative", lambda: C.FTSMCConfig(kappa1=-18), "kappa1"),
    ("A2 j even", lambda: C.NTSMCConfig(j=4), "j"),
    ("A2 ratio", lambda: C.NTSMCConfig(j=7, l=3), "j/l"),
    ("A3 w_bar zero", lambda: C.ATDCConfig(w_bar=0), "w_bar"),
    ("A3 decay reading", lambda: C.ATDCConfig(decay="linear"), "decay"),
    ("A4 rho1 half", lambda: C.AFxTSMCConfig(rho1=0.5), "rho1"),
    ("A4 mu1 one", lambda: C.AFxTSMCConfig(mu1=1.0), "mu1"),
    ("A4 gamma reading", lambda: C.AFxTSMCConfig(gamma_reading="psi2"), "gamma_reading"),
    ("A4 floor nan", lambda: C.AFxTSMCConfig(upsilon_floor=np.nan), "upsilon_floor"),
    ("A4 theta0 zero", lambda: C.AFxTSMCConfig(theta0=0.0), "theta0"),
    ("TOSMO bound", lambda: C.TOSMOGains.from_bound(-20), "bound"),
    ("FxTDO gain", lambda: C.FxTDOGains(xi1=0), "xi1"),
    ("observer kind", lambda: C.make_observer("observer4", 0.001), "observer kind"),
    ("controller dt", lambda: C.AFxTSMC(RobotModel(), dt=0.0, torque_limit=np.ones(3)), "dt"),
    ("controller obs shape", lambda: C.AFxTSMC.from_env(FaraAT2Env()).predict(np.zeros(18)), "observation"),
    ("controller obs nan", lambda: C.FTSMC.from_env(FaraAT2Env()).predict(np.full(19, np.nan)), "NaN"),
]


@pytest.mark.parametrize("case, call, match", LIBRARY_CASES, ids=[c[0] for c in LIBRARY_CASES])
def test_library_rejects(case, call, match):
    with pytest.raises(ValueError, match=match):
        call()


def _actions():
    env = FaraAT2Env()
    env.reset(seed=0)
    return env


ACTION_CASES = [
    ("action nan", [np.nan, 0, 0], "finite"),
    ("action inf", [0, np.inf, 0], "finite"),
    ("action short", [0, 0], "shape"),
    ("action column", [[0], [0], [0]], "shape"),
    ("action text", "abc", "action"),
    ("action object", [object(), 0, 0], "action"),
]


@pytest.mark.parametrize("case, action, match", ACTION_CASES, ids=[c[0] for c in ACTION_CASES])
def test_env_rejects_action_and_state_is_untouched(case, action, match):
    env, ref = _actions(), _actions()
    a = np.array([0.01, -0.02, 0.005])
    env.step(a), ref.step(a)
    with pytest.raises(ValueError, match=match):
        env.step(action)
    # After the rejected step both envs continue identically, bit for bit.
    for _ in range(20):
        o1 = env.step(a)[0]
        o2 = ref.step(a)[0]
    np.testing.assert_array_equal(o1, o2)


CLI_CASES = [
    ("reproduce duration", ["reproduce", "--duration", "-1"], "duration"),
    ("reproduce experiments", ["reproduce", "--experiments", "example9"], "unknown experiment"),
    ("reproduce jobs", ["reproduce", "--jobs", "0"], "--jobs"),
    ("reproduce seed -1", ["reproduce", "--out", "X", "--seed", "-1"], "--seed"),
    ("reproduce seed 2**32", ["reproduce", "--out", "X", "--seed", str(2**32)], "--seed"),
    ("reproduce duration 1e-9", ["reproduce", "--out", "X", "--duration", "1e-9"], "--duration"),
    ("reproduce duration 0.0004", ["reproduce", "--out", "X", "--duration", "0.0004"], "--duration"),
    ("reproduce duration 1e12", ["reproduce", "--out", "X", "--duration", "1e12"], "--duration"),
    ("reproduce experiments twice", ["reproduce", "--out", "X", "--experiments", "example2,example2"],
     "more than once"),
    ("reproduce experiments overlap", ["reproduce", "--out", "X", "--experiments",
                                       "variants,example1,variants"], "more than once"),
    ("reproduce out empty", ["reproduce", "--out", ""], "--out"),
    ("reproduce jobs huge", ["reproduce", "--out", "X", "--jobs", "100000"], "--jobs"),
    ("train timesteps", ["train", "--out", "X", "--timesteps", "0"], "timesteps"),
    ("train algo", ["train", "--out", "X", "--algo", "dqn"], "algo"),
    ("train mode", ["train", "--out", "X", "--mode", "hybrid"], "mode"),
    ("train scenario", ["train", "--out", "X", "--scenario", "moon"], "unknown scenario"),
    ("train hyperparams missing", ["train", "--out", "X", "--hyperparams", "/nonexistent.yml"], "is not an existing file"),
    ("train set syntax", ["train", "--out", "X", "--set", "batch_size"], "key=value"),
    ("train env option", ["train", "--out", "X", "--set", "env_kwargs.gravity=3"], "unknown env_kwargs"),
    ("train env value", ["train", "--out", "X", "--set", "env_kwargs.mismatch=2"], "mismatch"),
    ("train wrapper option", ["train", "--out", "X", "--set", "env_kwargs.colour=red"], "unknown env_kwargs"),
    ("train wrapper value", ["train", "--out", "X", "--set", "env_kwargs.action_repeat=0"], "action_repeat"),
    ("train resume empty", ["train", "--out", "{tmp}/none", "--resume"], "no checkpoint"),
    ("evaluate controller", ["evaluate", "--controllers", "A9"], "unknown controller"),
    ("evaluate scenario", ["evaluate", "--scenario", "moon", "--controllers", "A4"], "unknown scenario"),
    ("evaluate agent path", ["evaluate", "--agent", "{tmp}/missing"], "is not an existing folder"),
    ("evaluate nothing", ["evaluate"], "nothing to evaluate"),
    ("evaluate episodes", ["evaluate", "--controllers", "A4", "--episodes", "0"], "episodes"),
    ("evaluate duration", ["evaluate", "--controllers", "A4", "--duration", "nan"], "duration"),
    # An unknown env option is a one-line refusal here, not gym.make's TypeError.
    ("evaluate env-kwargs unknown", ["evaluate", "--controllers", "A4", "--env-kwargs", "bogus=1"],
     "unknown env option 'bogus'"),
    ("evaluate env-kwargs mismatch", ["evaluate", "--controllers", "A4", "--env-kwargs",
                                      "mismatch=2"], "mismatch must be a finite number in [0, 1)"),
]


@pytest.mark.parametrize("case, argv, match", CLI_CASES, ids=[c[0] for c in CLI_CASES])
def test_cli_rejects(case, argv, match, tmp_path, capsys, monkeypatch):
    if argv[0] == "train" and not _argparse_level(argv):
        # Without the rl extra, train refuses for that reason first (tests/fara_app/test_cli.py).
        pytest.importorskip("stable_baselines3")
    if "--env-kwargs" in argv:
        # Without yaml, --env-kwargs refuses for that reason first (tests/fara_app/test_cli.py).
        pytest.importorskip("yaml")
    monkeypatch.chdir(tmp_path)
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    # Whether argparse (its types, choices) or a later check refuses, the CLI's contract
    # is the same: one line on stderr, exit status 2, nothing written.
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2, (code, err)
    assert match in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1, err
    assert sorted(p.name for p in tmp_path.iterdir()) == [], "work started before the input was checked"


def _argparse_level(argv):
    # argparse rejects types and choices itself (exit 2 via SystemExit)
    text = " ".join(argv)
    return any(k in text for k in ("--duration -1", "example9", "--algo dqn", "--mode hybrid",
                                   "--timesteps 0", "--episodes 0", "--duration nan"))


@pytest.mark.parametrize("value", ["garbage", "Numba"])
def test_cli_refuses_a_bad_backend_in_one_line(value, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("FARA_GYM_BACKEND", value)
    assert main(["reproduce", "--out", str(tmp_path / "X"), "--duration", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "FARA_GYM_BACKEND" in err[0], err
    assert not (tmp_path / "X").exists()


def test_cli_error_as_a_process_has_no_traceback():
    proc = subprocess.run([sys.executable, "-m", "fara_app", "evaluate", "--controllers", "A9"],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert "unknown controller" in proc.stderr and "Traceback" not in proc.stderr


def test_the_table_is_large_enough():
    # The reliability issue asks for at least 40 distinct cases.
    assert len(LIBRARY_CASES) + len(ACTION_CASES) + len(CLI_CASES) >= 40


# ---------------------------------------------------------------- reproduce, as a library call
def _reproduce(out, **kw):
    from fara_app.reproduce import reproduce

    return reproduce(out, **{"duration_s": 2.0, "experiments": ("example2",), "jobs": 1,
                             "figures": False, **kw})


REPRODUCE_CASES = [
    ("seed -1", {"seed": -1}, "--seed"),
    ("seed 2**32", {"seed": 2**32}, "--seed"),
    ("seed float", {"seed": 1.5}, "--seed"),
    ("seed text", {"seed": "0"}, "--seed"),
    ("duration 1e-9", {"duration_s": 1e-9}, "--duration"),
    ("duration 0.0004", {"duration_s": 0.0004}, "--duration"),
    ("duration 1.5", {"duration_s": 1.5}, "--duration"),
    ("duration 1e12", {"duration_s": 1e12}, "--duration"),
    ("duration nan", {"duration_s": float("nan")}, "--duration"),
    ("duration text", {"duration_s": "30"}, "--duration"),
    ("experiments duplicate", {"experiments": ("example2", "example2")}, "more than once"),
    ("experiments unknown", {"experiments": ("example2", "example7")}, "unknown experiment"),
    ("experiments empty", {"experiments": ()}, "--experiments"),
    ("experiments a string", {"experiments": "example2"}, "--experiments"),
    ("jobs 0", {"jobs": 0}, "--jobs"),
    ("jobs 1000", {"jobs": 1000}, "--jobs"),
]


@pytest.mark.parametrize("case, kw, match", REPRODUCE_CASES, ids=[c[0] for c in REPRODUCE_CASES])
def test_reproduce_refuses_before_any_work(case, kw, match, tmp_path):
    out = tmp_path / "out"
    with pytest.raises(ValueError, match=match):
        _reproduce(out, **kw)
    assert not out.exists(), "work started before the input was checked"


def _read_only(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    return ro


OUT_CASES = [
    ("out empty", lambda tmp: "", "--out"),
    ("out blank", lambda tmp: "   ", "--out"),
    ("out a file", lambda tmp: (tmp / "f").write_text("x") and tmp / "f", "is a file"),
    ("out under a file", lambda tmp: (tmp / "f").write_text("x") and tmp / "f" / "sub", "is a file"),
    ("out read-only", _read_only, "not writable"),
    ("out under read-only", lambda tmp: _read_only(tmp) / "sub", "not writable"),
    ("out None", lambda tmp: None, "--out"),
    ("out on a pseudo file system", lambda tmp: _unwritable_system_folder() / "results", "not writable"),
]


def _unwritable_system_folder():
    # /sys refuses new entries even to root (sysfs): a folder no permission bit describes.
    from pathlib import Path

    p = Path("/sys/kernel")
    try:
        (p / "fara-gym-probe").mkdir()
    except OSError:
        return p
    (p / "fara-gym-probe").rmdir()
    pytest.skip("no unwritable system folder here")


@pytest.mark.parametrize("case, make, match", OUT_CASES, ids=[c[0] for c in OUT_CASES])
def test_output_folders_are_checked_before_any_work(case, make, match, tmp_path):
    import os

    if "read-only" in case and os.geteuid() == 0:
        pytest.skip("root may write into a read-only folder (see the pseudo file system case)")
    out = make(tmp_path)
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    with pytest.raises(ValueError, match=match):
        _reproduce(out)
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before


@pytest.mark.parametrize("value", ["garbage", "NUMBA", ""])
def test_reproduce_refuses_a_bad_backend_before_any_work(value, tmp_path, monkeypatch):
    monkeypatch.setenv("FARA_GYM_BACKEND", value)
    with pytest.raises(ValueError, match="FARA_GYM_BACKEND"):
        _reproduce(tmp_path / "out")
    assert not (tmp_path / "out").exists()
