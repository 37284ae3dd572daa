"""A checkpoint is deleted complete-or-absent too (issue 17's class: a kill at any moment
leaves no torn checkpoint under a final ``step_`` name).

Checkpoints are deleted in two places: ``prune`` (keeping the newest ``KEEP``) and ``save``
replacing a checkpoint of the same step left by an earlier attempt. A kill -9 inside
``shutil.rmtree`` of such a folder is simulated by an rmtree that removes one file and then
raises, as the process would stop there."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from agents import checkpoints as ckpt

_RMTREE = shutil.rmtree  # the real one (the test patches the module's attribute)


class _Model:
    """What ``save`` needs of a model: ``save(path)`` writing a file."""

    def save(self, path: str) -> None:
        Path(path).write_bytes(b"weights" * 100)


class _Killed(BaseException):
    """The process stopping inside rmtree (not an Exception: nothing may catch it)."""


def _rmtree_killed_midway(path, ignore_errors=False, **kwargs):
    files = sorted(p for p in Path(path).rglob("*") if p.is_file())
    if files:
        files[0].unlink()  # one file gone, then the kill
    raise _Killed


def _final_folders_verify(folder: Path) -> None:
    for p in folder.glob(f"{ckpt.PREFIX}*"):
        assert ckpt.verify(p) is not None, f"{p.name} is torn"


@pytest.mark.parametrize("case", ["prune", "replace_same_step"])
def test_a_kill_while_deleting_a_checkpoint_leaves_no_torn_one(case, tmp_path, monkeypatch):
    folder = tmp_path / "checkpoints"
    for steps in (60, 120):
        ckpt.save(folder, steps, _Model(), None, {"seed": 0})
    monkeypatch.setattr(ckpt.shutil, "rmtree", _rmtree_killed_midway)
    with pytest.raises(_Killed):
        # prune: a third checkpoint makes step 60 the one to delete (KEEP = 2); replace:
        # step 120 saved again, as a resumed attempt does.
        ckpt.save(folder, 180 if case == "prune" else 120, _Model(), None, {"seed": 0})
    monkeypatch.setattr(ckpt.shutil, "rmtree", _RMTREE)
    _final_folders_verify(folder)
    assert ckpt.damaged(folder) == []
    assert ckpt.latest(folder)[1]["steps"] == (180 if case == "prune" else 60)
    # What the kill left is a temporary, which the next run's start removes.
    ckpt.remove_torn(folder)
    assert not list(folder.glob(f"{ckpt.TMP_PREFIX}*"))
    _final_folders_verify(folder)


def test_prune_and_replace_still_delete(tmp_path):
    folder = tmp_path / "checkpoints"
    for steps in (60, 120, 180, 120):
        ckpt.save(folder, steps, _Model(), None, {"seed": 0})
    assert sorted(p.name for p in folder.iterdir()) == ["step_000000000120", "step_000000000180"]
