"""The output folder of reproduce and bench, and the one mechanism every command writes
through (``fara_gym.experiments.io.writing`` and ``staged``): one run per folder, one
writer per folder, every OS error one line naming the path, obstacles found before any
simulation, and a preflight probe that writes real bytes."""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from fara_app.cli import main
from fara_app import reproduce as rep
from fara_gym.experiments.io import folder_lock, staged, writing

VARIANTS = ("variants",)  # two runs of 2 s: A3_paper and A4_fast_observer


def _tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def _temporaries(root: Path) -> list[str]:
    return sorted(n for n in _tree(root) if ".tmp" in n or ".publish" in n or ".probe" in n)


def _error_lines(capsys) -> list[str]:
    """The error lines on stderr (a progress bar may share it); no traceback anywhere."""
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    return [line for line in err.splitlines() if "error:" in line]


def _no_run(*a, **k):
    raise AssertionError("a run was simulated")


# ---------------------------------------------------------------- one run per folder
def test_the_runs_digest_is_the_same_for_two_reproductions_with_the_same_numbers(tmp_path):
    a = rep.reproduce(tmp_path / "a", 2.0, VARIANTS, jobs=1, figures=False)
    b = rep.reproduce(tmp_path / "b", 2.0, VARIANTS, jobs=1, figures=False)
    assert a["runs_digest"] == b["runs_digest"] and a["runs"] == b["runs"]
    for folder in ("a", "b"):
        assert a["runs_digest"] in (tmp_path / folder / "tables.md").read_text()
    # ... and a record whose numbers changed still does not verify
    record = json.loads((tmp_path / "a" / "runs" / "A3_paper.json").read_text())
    record["simulated_s"] += 1e-12
    assert rep.record_digest(record) != record["record_sha256"]


def test_an_interrupted_reproduction_leaves_the_previous_tables_and_results_together(tmp_path, monkeypatch):
    out = tmp_path / "rep"
    rep.reproduce(out, 2.0, VARIANTS, jobs=1, figures=False)
    before = {n: (out / n).read_bytes() for n in ("tables.md", "results.json")}

    class Stop(Exception):
        pass

    write_json = rep.write_json

    def stop_at_results(path, data):
        if Path(path).name == "results.json":
            raise Stop  # a kill after tables.md was written for the new runs
        return write_json(path, data)

    monkeypatch.setattr(rep, "write_json", stop_at_results)
    with pytest.raises(Stop):
        rep.reproduce(out, 2.5, VARIANTS, jobs=1, figures=False)  # other runs: another digest
    assert {n: (out / n).read_bytes() for n in before} == before
    digest = json.loads(before["results.json"])["runs_digest"]
    assert digest in before["tables.md"].decode()
    assert _temporaries(out) == []


def test_a_publish_killed_after_its_commit_is_completed_by_the_next_writer(tmp_path):
    folder = tmp_path / "f"
    with writing(folder, "test") as out, staged(out, last="z.json") as stage:
        for name in ("a.txt", "sub/b.txt", "z.json"):
            (stage / name).parent.mkdir(parents=True, exist_ok=True)
            (stage / name).write_text("old " + name)
    script = f"""
import os, signal
import fara_gym.experiments.io as io
replace = io.os.replace
def kill_after_first(src, dst):
    replace(src, dst)
    if ".publish-ready" in str(src):
        os.kill(os.getpid(), signal.SIGKILL)
io.os.replace = kill_after_first
with io.writing({str(folder)!r}, "test") as out, io.staged(out, last="z.json") as stage:
    for name in ("a.txt", "sub/b.txt", "z.json"):
        (stage / name).parent.mkdir(parents=True, exist_ok=True)
        (stage / name).write_text("new " + name)
"""
    proc = subprocess.run([os.sys.executable, "-c", script], capture_output=True, text=True)
    assert proc.returncode == -9, proc.stderr
    assert (folder / "a.txt").read_text() == "new a.txt"  # mixed: one file moved
    assert (folder / "z.json").read_text() == "old z.json"
    with writing(folder, "test"):  # the next writer completes the publish first
        pass
    assert {n: (folder / n).read_text() for n in ("a.txt", "sub/b.txt", "z.json")} == {
        n: "new " + n for n in ("a.txt", "sub/b.txt", "z.json")}
    assert _temporaries(folder) == []


# ---------------------------------------------------------------- one writer per folder
@pytest.mark.parametrize("argv", [["reproduce", "--experiments", "variants", "--duration", "2"],
                                  ["bench", "--quick"]], ids=["reproduce", "bench"])
def test_a_second_writer_is_refused_before_any_work(argv, tmp_path, capsys, monkeypatch):
    from fara_app import bench

    monkeypatch.setattr(rep, "run_one", _no_run)
    monkeypatch.setattr(bench, "measure", _no_run)
    out = tmp_path / "busy"
    with folder_lock(out, "reproduction"):
        before = _tree(out)
        code = main([*argv, "--out", str(out)])
        assert _tree(out) == before
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "in use by another" in err[0], err


# ---------------------------------------------------------------- OS errors
@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EACCES, errno.EROFS, errno.ENOTDIR,
                                  errno.EISDIR, errno.EDQUOT, errno.EIO])
@pytest.mark.parametrize("filename", [None, "somewhere/file"], ids=["no file name", "file name"])
def test_every_os_error_is_one_line_naming_the_path_and_the_reason(code, filename, tmp_path, capsys,
                                                                  monkeypatch):
    def fail(*a, **k):
        raise OSError(code, os.strerror(code), *([filename] if filename else []))

    monkeypatch.setattr(rep, "write_bytes", fail)
    out = tmp_path / "rep"
    status = main(["reproduce", "--experiments", "variants", "--duration", "2", "--jobs", "1",
                   "--no-figures", "--out", str(out)])
    err = _error_lines(capsys)
    assert status == 2 and len(err) == 1, err
    assert os.strerror(code) in err[0] and (filename or str(out)) in err[0]
    assert not out.exists() or _temporaries(out) == []


@pytest.fixture
def small_disk(tmp_path):
    """A 256 KiB tmpfs (root only: mount), the full disk a user may have."""
    mount = tmp_path / "disk"
    mount.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a tmpfs needs root")
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mount)]).returncode:
        pytest.skip("cannot mount a tmpfs here")
    yield mount
    subprocess.run(["umount", "-l", str(mount)])


def _fill(disk: Path, leave: int) -> None:
    """Fill ``disk`` to the last byte, then free ``leave`` bytes again."""
    fd = os.open(disk / "filler", os.O_WRONLY | os.O_CREAT)
    try:
        while True:
            os.write(fd, bytes(4096))
    except OSError as exc:
        assert exc.errno == errno.ENOSPC
    finally:
        os.close(fd)
    os.truncate(disk / "filler", max(os.path.getsize(disk / "filler") - leave, 0))


@pytest.mark.parametrize("argv", [["reproduce", "--experiments", "variants", "--duration", "2"],
                                  ["evaluate", "--controllers", "A4", "--duration", "0.05"],
                                  ["bench", "--quick"]], ids=["reproduce", "evaluate", "bench"])
def test_a_full_disk_is_found_by_the_probe_before_the_work(argv, small_disk, capsys, monkeypatch):
    from agents import evaluate as ev
    from fara_app import bench

    monkeypatch.setattr(rep, "run_one", _no_run)
    monkeypatch.setattr(bench, "measure", _no_run)
    monkeypatch.setattr(ev, "run_episode", _no_run)
    _fill(small_disk, leave=16 * 1024)  # an empty file still fits: 16 KiB are free
    out = small_disk / "out"
    code = main([*argv, "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "No space left on device" in err[0], err
    assert str(small_disk) in err[0] and not out.exists()
    assert sorted(p.name for p in small_disk.iterdir()) == ["filler"]


def test_a_disk_that_fills_during_the_work_is_one_line_and_leaves_no_temporary(small_disk, capsys):
    _fill(small_disk, leave=100 * 1024)  # the probe passes; the figures do not fit
    out = small_disk / "out"
    code = main(["reproduce", "--experiments", "variants", "--duration", "2", "--jobs", "1",
                 "--out", str(out)])
    err = _error_lines(capsys)
    assert code == 2 and len(err) == 1 and "No space left on device" in err[0], err
    assert _temporaries(out) == []


# ---------------------------------------------------------------- obstacles
@pytest.mark.parametrize("case, make, argv", [
    ("runs is a file", lambda o: (o.mkdir(), (o / "runs").write_text("x")),
     ["reproduce", "--experiments", "variants", "--duration", "2"]),
    ("a figure's name is a folder", lambda o: (o / "fig5_tracking.png").mkdir(parents=True),
     ["reproduce", "--experiments", "example2", "--duration", "2"]),
    ("tables.md is a folder", lambda o: (o / "tables.md").mkdir(parents=True),
     ["reproduce", "--experiments", "variants", "--duration", "2", "--no-figures"]),
    ("results.json is a folder", lambda o: (o / "results.json").mkdir(parents=True),
     ["reproduce", "--experiments", "variants", "--duration", "2"]),
    ("bench.json is a folder", lambda o: (o / "bench.json").mkdir(parents=True), ["bench", "--quick"]),
    ("a plot's name is a folder", lambda o: (o / "bench_world.png").mkdir(parents=True), ["bench", "--quick"]),
    ("out is a file", lambda o: o.write_text("x"), ["bench", "--quick"]),
    ("the parent is a file", lambda o: o.parent.joinpath("p").write_text("x"), ["reproduce"]),
])
def test_an_obstacle_is_found_before_any_simulation(case, make, argv, tmp_path, capsys, monkeypatch):
    from fara_app import bench

    monkeypatch.setattr(rep, "run_one", _no_run)
    monkeypatch.setattr(bench, "measure", _no_run)
    out = tmp_path / "out" if case != "the parent is a file" else tmp_path / "p" / "out"
    make(tmp_path / "out")
    before = _tree(tmp_path)
    code = main([*argv, "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "Traceback" not in err[0], err
    assert _tree(tmp_path) == before


@pytest.mark.parametrize("command", ["reproduce", "evaluate", "bench"])
def test_a_nul_character_in_out_is_one_line_naming_out(command, tmp_path, capsys, monkeypatch):
    if command == "reproduce":  # without the repro extra it stops first, naming the extra
        pytest.importorskip("matplotlib")
        pytest.importorskip("tqdm")
    monkeypatch.chdir(tmp_path)
    argv = {"reproduce": ["reproduce", "--duration", "2", "--no-figures"],
            "evaluate": ["evaluate", "--controllers", "A4", "--episodes", "1", "--duration", "2"],
            "bench": ["bench", "--quick"]}[command]
    assert main([*argv, "--out", "x\x00y"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--out" in err[0] and "NUL" in err[0], err
    assert list(tmp_path.iterdir()) == []
