"""The layers import only downward: the table is ``fara_gym.layers.LAYERS``, the check
scans every import statement of the source with ``ast`` (function-level lazy imports and
``TYPE_CHECKING`` blocks included), and the checker is shown to catch an upward import."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from fara_gym import layers

ROOT = Path(__file__).resolve().parents[2]


def test_every_import_follows_the_layer_table():
    modules = layers.source_modules(ROOT)
    assert {"fara_gym.env", "controllers.base", "agents.train", "fara_gym.cli",
            "fara_gym.experiments.reproduce", "scripts.bench"} <= set(modules)  # the scan sees the tree
    violations = layers.check(ROOT)
    assert not violations, "\n".join(map(str, violations))


@pytest.fixture
def tree(tmp_path):
    """A copy of the source folders, to break on purpose."""
    for top in layers.SOURCE_ROOTS:
        shutil.copytree(ROOT / top, tmp_path / top, ignore=shutil.ignore_patterns("__pycache__", "*.zip", "*.pkl"))
    assert layers.check(tmp_path) == []  # the copy is as clean as the source
    return tmp_path


def _append(path: Path, code: str) -> None:
    path.write_text(path.read_text() + "\n" + code + "\n")


@pytest.mark.parametrize("module, code, imported", [
    # A lazy import inside a function, upward from controllers to agents.
    ("controllers/base.py", "def _late():\n    from agents.wrappers import ControllerActionWrapper", "agents.wrappers"),
    # The env core reaching into the application layer.
    ("fara_gym/env.py", "def _cli():\n    import fara_gym.cli", "fara_gym.cli"),
    # The analysis layer (used by agents) importing the reproduction.
    ("fara_gym/experiments/rollout.py", "from fara_gym.experiments import reproduce", "fara_gym.experiments.reproduce"),
    # agents importing the CLI, relative form.
    ("agents/train.py", "def _f():\n    from fara_gym import cli", "fara_gym.cli"),
    ("controllers/smc.py", "from . import _nothing_here\nfrom ..agents import policy", "agents.policy"),
    # controllers pulling in a learning framework or the simulator.
    ("controllers/atdc.py", "def _f():\n    import torch", "torch"),
    ("controllers/laws.py", "import pybullet as pb", "pybullet"),
    ("fara_gym/model.py", "from stable_baselines3 import SAC", "stable_baselines3"),
])
def test_an_upward_import_fails_the_check(tree, module, code, imported):
    _append(tree / module, code)
    violations = layers.check(tree)
    name = module[:-3].replace("/", ".")
    assert [(v.module, v.imported) for v in violations] == [(name, imported)], violations
    assert "may not import" in violations[0].reason


def test_a_module_outside_the_table_fails_the_check(tree, monkeypatch):
    monkeypatch.setattr(layers, "LAYERS", tuple((n, p) for n, p in layers.LAYERS if n != "agents"))
    monkeypatch.setattr(layers, "_RANK", {n: r for r, (n, _) in enumerate(layers.LAYERS)})
    assert {v.module for v in layers.check(tree)} >= {"agents", "agents.train"}


def test_importing_controllers_or_the_model_loads_no_simulator_or_learning_library():
    # The table covers direct imports; this covers what they pull in transitively (the
    # controllers and the model are used in SB3 worker processes and must stay light).
    code = ("import sys, controllers, fara_gym.model\n"
            "print(sorted({m.split('.')[0] for m in sys.modules} & "
            "{'pybullet', 'pybullet_data', 'torch', 'stable_baselines3', 'agents'}))\n"
            "print('controllers.afxtsmc' in sys.modules, 'fara_gym.sim' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.splitlines()
    assert out == ["[]", "True False"], out


def test_no_module_reads_another_objects_private_attribute(tree):
    violations = layers.private_reads(ROOT)
    assert not violations, "\n".join(map(str, violations))
    _append(tree / "agents/wrappers.py", "def _peek(policy):\n    return policy.observer._q")
    assert [(v.module, v.imported) for v in layers.private_reads(tree)] == [
        ("agents.wrappers", "policy.observer._q")]
