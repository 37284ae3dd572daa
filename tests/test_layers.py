"""The import direction of the layers: env core -> controllers -> agents, never back."""

import subprocess
import sys


def _modules_after(stmt: str) -> set[str]:
    code = f"import sys; {stmt}; print('\\n'.join(sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return {m.split(".")[0] for m in out.stdout.split()}


def test_controllers_import_no_simulator_or_learning_library():
    mods = _modules_after("import controllers")
    assert not mods & {"pybullet", "torch", "stable_baselines3"}, mods


def test_environment_core_imports_no_controllers_or_agents():
    mods = _modules_after("import fara_gym.env, fara_gym.model")
    assert not mods & {"controllers", "agents", "torch", "stable_baselines3"}, mods
