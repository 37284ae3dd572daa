"""A pytest plugin that makes every optional extra's package unimportable, as on a core
install (``pip install fara-gym`` with no extra): ``PYTHONPATH=tests/install python -m
pytest -p block_extras``. ``.ci/run`` runs the default suite so, and
``test_optional_extras.py`` collects with it; every test of an optional package must skip
(``pytest.importorskip``) instead of failing.

A test's own Python subprocesses (the CLI as a process, the reproduction's worker pool)
are blocked too: this sets ``FARA_GYM_BLOCK_EXTRAS=1``, which they inherit, and the
``sitecustomize`` beside this file, which Python imports at start-up from the same
``PYTHONPATH``, imports this module again there. A subprocess started with an environment
of its own (no ``PYTHONPATH`` to this folder, or without the variable) is not blocked.
"""

from __future__ import annotations

import os
import sys

# The optional extras' packages (pyproject.toml: repro, fast, rl, video, study, test, and
# the MuJoCo peer of the benchmark); none is a core dependency.
EXTRAS = ("torch", "stable_baselines3", "numba", "matplotlib", "rl_zoo3", "moviepy", "ray",
          "yaml", "tqdm", "tensorboard", "rich", "mujoco")

ENV_FLAG = "FARA_GYM_BLOCK_EXTRAS"

for _name in EXTRAS:
    sys.modules[_name] = None  # 'import name' (and of any submodule) now raises ImportError
os.environ[ENV_FLAG] = "1"
