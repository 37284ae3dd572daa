"""The README's Python snippets run as printed (env, vector env, a controller's episode)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_snippets_run(capsys):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), re.S)
    assert len(blocks) == 2  # the environment, then a controller
    namespace: dict = {}
    try:
        exec(compile(blocks[0], str(README), "exec"), namespace)
        assert namespace["envs"].num_envs == 16 and namespace["q"].shape == (3,)
    finally:
        for name in ("env", "envs"):
            if name in namespace:
                namespace.pop(name).close()
    try:
        exec(compile(blocks[1], str(README), "exec"), namespace)  # reuses the first's imports
        # AFxTSMC has the arm on the reference within 1 s of the paper's setup: its error
        # after 1000 steps is about 1e-7 rad (the transient's RMSE is ~0.1 rad), so a bound
        # of 1e-3 rad checks that the episode ran with the controller in the loop.
        assert np.all(np.abs(namespace["info"]["tracking_error"]) < 1e-3)
    finally:
        if "env" in namespace:
            namespace["env"].close()
    assert "[" in capsys.readouterr().out  # the printed tracking error
