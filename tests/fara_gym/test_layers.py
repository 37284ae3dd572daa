"""The layers import only downward: the table is ``fara_gym.layers.LAYERS``, the check
scans every import statement of the source with ``ast`` (function-level lazy imports and
``TYPE_CHECKING`` blocks included) and every import by string (importlib, ``__import__``,
runpy, Gymnasium entry points, ``exec``/``eval`` of a constant), and the checker is shown to
catch each form of an upward import; likewise for reads of another module's private names."""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from fara_gym import layers

ROOT = Path(__file__).resolve().parents[2]


def test_every_import_follows_the_layer_table():
    modules = layers.source_modules(ROOT)
    assert {"fara_gym.env", "controllers.base", "agents.train", "fara_app.cli",
            "fara_app.reproduce", "scripts.bench"} <= set(modules)  # the scan sees the tree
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
    ("fara_gym/env.py", "def _cli():\n    import fara_app.cli", "fara_app.cli"),
    # The analysis layer (used by agents) importing the reproduction.
    ("fara_gym/experiments/rollout.py", "from fara_app import reproduce", "fara_app.reproduce"),
    # agents importing the CLI, relative form.
    ("agents/train.py", "def _f():\n    from fara_app import cli", "fara_app.cli"),
    ("controllers/smc.py", "from . import _nothing_here\nfrom ..agents import policy", "agents.policy"),
    # controllers pulling in a learning framework or the simulator.
    ("controllers/atdc.py", "def _f():\n    import torch", "torch"),
    ("controllers/laws.py", "import pybullet as pb", "pybullet"),
    ("fara_gym/model.py", "from stable_baselines3 import SAC", "stable_baselines3"),
    # importlib, plain and aliased, relative to its package argument; __import__; runpy.
    ("controllers/base.py", "import importlib\ndef _f():\n    return importlib.import_module('agents')", "agents"),
    ("fara_gym/env.py", "from importlib import import_module as im\ndef _f():\n    return im('fara_app.cli')",
     "fara_app.cli"),
    ("agents/train.py", "import importlib\nimportlib.import_module('.cli', package='fara_app')", "fara_app.cli"),
    ("fara_gym/model.py", "def _f():\n    return __import__('agents.train')", "agents.train"),
    ("agents/study.py", "import runpy\nrunpy.run_module('scripts.bench')", "scripts.bench"),
    # Gymnasium entry points: keyword strings, and a string a loop passes to register.
    ("fara_gym/spaces.py", "import gymnasium as gym\ngym.register(id='X-v0', entry_point='agents.envs:Foo')",
     "agents.envs"),
    ("controllers/smc.py", "from gymnasium import register\n"
     "register(id='X-v0', entry_point='fara_gym.env:FaraAT2Env', vector_entry_point='agents.envs:Vec')",
     "agents.envs"),
    ("fara_gym/batch.py", "for _e in ('fara_app.cli:main',):\n    pass", "fara_app.cli"),
    # The core registering an agents' env by string.
    ("fara_gym/__init__.py", "register(id='Other-v0', entry_point='agents.envs:make_residual')", "agents.envs"),
    # exec / eval of a constant string that imports.
    ("controllers/laws.py", "exec('import torch')", "torch"),
    ("controllers/atdc.py", "POLICY = 'stable_baselines3.sac:SAC'", "stable_baselines3.sac"),
    ("controllers/observers.py", "def _f():\n    return eval('__import__(\"agents\")')", "agents"),
])
def test_an_upward_import_fails_the_check(tree, module, code, imported):
    _append(tree / module, code)
    violations = layers.check(tree)
    name = module[:-3].replace("/", ".").removesuffix(".__init__")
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
            # A None entry is an import blocked (tests/install/block_extras.py), not a load.
            "print(sorted({m.split('.')[0] for m, v in sys.modules.items() if v is not None} & "
            "{'pybullet', 'pybullet_data', 'torch', 'stable_baselines3', 'agents'}))\n"
            "print('controllers.afxtsmc' in sys.modules, 'fara_gym.sim' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.splitlines()
    assert out == ["[]", "True False"], out


def test_no_upward_import_is_allowed():
    assert layers.ALLOWED_UPWARD == {}
    assert [name for name, _ in layers.LAYERS] == ["core", "analysis", "controllers", "agents", "application"]
    # One folder per layer: every entry is a package (a folder), and the application is
    # the fara_app package and the scripts.
    for _, prefixes in layers.LAYERS:
        assert all((ROOT / p.replace(".", "/")).is_dir() for p in prefixes), prefixes
    assert dict(layers.LAYERS)["application"] == ("fara_app", "scripts")


def test_fara_gym_references_no_module_above_it():
    # Lazily or not, by import statement or by string (Gymnasium entry points included).
    modules = layers.source_modules(ROOT)
    known = set(modules)
    above = ("controllers", "agents", "fara_app", "scripts")
    found = []
    for module, path in modules.items():
        if layers.layer_of(module) not in ("core", "analysis"):
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"))
        found += [(module, line, imported) for line, imported, _ in
                  layers._imports(tree, module, path.name == "__init__.py", known)
                  if imported.split(".")[0] in above]
    assert found == []


def test_import_fara_gym_registers_only_its_own_ids():
    code = ("import sys, fara_gym\n"
            "from gymnasium.envs.registration import registry\n"
            "print(sorted(i for i, s in registry.items() if isinstance(s.entry_point, str)"
            " and s.entry_point.startswith(('fara_gym', 'agents', 'controllers', 'fara_app'))))\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('agents', 'controllers', 'fara_app')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.splitlines()
    assert out == ["['FaraAT2-v0']", "[]"], out


def test_no_module_reads_another_objects_private_attribute():
    violations = layers.private_reads(ROOT)
    assert not violations, "\n".join(map(str, violations))


@pytest.mark.parametrize("module, code, text", [
    ("agents/wrappers.py", "def _peek(policy):\n    return policy.observer._q", "policy.observer._q"),
    ("fara_gym/batch.py", "from fara_gym.model import _secret", "from fara_gym.model import _secret"),
    ("agents/study.py", "def _f():\n    from .evaluate import _hidden, run_episode",
     "from agents.evaluate import _hidden"),
    ("agents/wrappers.py", "def _peek(p):\n    return getattr(p, '_q')", "getattr(p, '_q')"),
    ("agents/wrappers.py", "def _poke(p):\n    setattr(p.observer, '_q', 0)", "setattr(p.observer, '_q', 0)"),
    ("agents/wrappers.py", "def _has(p):\n    return hasattr(p, '_q')", "hasattr(p, '_q')"),
    ("agents/wrappers.py", "def _peek(p):\n    return vars(p)['_q']", "vars(p)['_q']"),
    ("agents/wrappers.py", "def _peek(p):\n    return p.__dict__['_q']", "p.__dict__['_q']"),
    ("agents/wrappers.py", "import operator\nPEEK = operator.attrgetter('observer._q')",
     "operator.attrgetter('observer._q')"),
    ("agents/wrappers.py", "from operator import methodcaller\nRUN = methodcaller('_step', 1)",
     "methodcaller('_step', 1)"),
])
def test_a_private_read_fails_the_check(tree, module, code, text):
    _append(tree / module, code)
    name = module[:-3].replace("/", ".")
    assert [(v.module, v.imported) for v in layers.private_reads(tree)] == [(name, text)]


def test_own_and_dunder_names_are_not_private_reads(tree):
    _append(tree / "agents/wrappers.py", "\n".join((
        "from fara_gym import __version__",
        "class _Own:",
        "    def f(self, p):",
        "        return (getattr(self, '_q'), vars(self)['_q'], self.__dict__['_q'], hasattr(cls, '_q'),",
        "                getattr(p, '__name__'), p.__dict__['__doc__'], super()._q)",
    )))
    assert layers.private_reads(tree) == []


# The packages whose function-level imports are held to ``layers.lazy_imports``.
LAZY_CHECKED = ("fara_app", "scripts", "fara_gym.experiments", "fara_gym.layers")


def test_no_function_level_import_without_a_reason():
    violations = layers.lazy_imports(ROOT, LAZY_CHECKED)
    assert not violations, "\n".join(map(str, violations))


@pytest.mark.parametrize("module, code, imported", [
    # numpy is no optional extra; fara_gym.spaces brings nothing that bench lacks ...
    ("fara_app/report.py", "def _f():\n    import numpy", "numpy"),
    ("fara_app/bench.py", "def _f():\n    from fara_gym.spaces import OBS", "fara_gym.spaces"),
    # ... nor the metrics to a script that already imports fara_gym.experiments.io.
    ("scripts/rl_gate_floor.py", "def _f():\n    from fara_gym.experiments import metrics", "fara_gym.experiments.metrics"),
])
def test_an_unneeded_function_level_import_fails_the_check(tree, module, code, imported):
    _append(tree / module, code)
    name = module[:-3].replace("/", ".")
    assert [(v.module, v.imported) for v in layers.lazy_imports(tree, LAZY_CHECKED)] == [(name, imported)]


@pytest.mark.parametrize("module, code", [
    ("fara_app/report.py", "def _f():\n    import matplotlib.pyplot"),  # an optional extra
    ("fara_app/report.py", "def _f():\n    import json"),  # the standard library is not checked
    # The CLI's module imports nothing of fara_gym: the env brings PyBullet and numba.
    ("fara_app/cli.py", "def _f():\n    from fara_gym.env import FaraAT2Env"),
])
def test_a_needed_function_level_import_passes_the_check(tree, module, code):
    _append(tree / module, code)
    assert layers.lazy_imports(tree, LAZY_CHECKED) == []


def test_a_function_level_import_that_breaks_a_cycle_passes_the_check(tree):
    _append(tree / "fara_app/bench.py", "def _f():\n    from fara_app import report")
    assert [v.imported for v in layers.lazy_imports(tree, ("fara_app.bench",))] == ["fara_app.report"]
    # Once fara_app.report imports fara_app.bench at module level, bench's import of
    # report inside a function is the one way round the cycle.
    _append(tree / "fara_app/report.py", "import fara_app.bench")
    assert layers.lazy_imports(tree, ("fara_app.bench",)) == []
