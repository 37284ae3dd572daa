"""Where the robot description lives, for an editable install, a wheel, or a bare checkout."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

URDF_NAME = "fara_at2.urdf"


def _urdf_dir() -> Path:
    # Installed (wheel or editable), the top-level urdf/ folder is the package
    # fara_gym.urdf (see [tool.setuptools] package-dir); in a bare checkout on sys.path
    # it is the sibling folder.
    try:
        path = Path(str(resources.files("fara_gym.urdf")))
        if (path / URDF_NAME).is_file():
            return path
    except ModuleNotFoundError:
        pass
    return Path(__file__).resolve().parent.parent / "urdf"


URDF_PATH: Path = _urdf_dir() / URDF_NAME
