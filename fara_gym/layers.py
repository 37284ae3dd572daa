"""The layers of the code base: the one table of who may import whom, and its checker.

Lowest layer first; a module may import modules of its own layer and of the layers
below, never above. A module belongs to the layer of the longest entry of ``LAYERS`` that
names it or one of its parent packages (so a new module inherits its package's layer).

| layer         | modules                                                        | may also not import |
|---------------|----------------------------------------------------------------|---------------------|
| `core`        | `fara_gym` (env, model, sim, spaces, kernels, references, …)   | torch, SB3          |
| `analysis`    | `fara_gym.experiments` (its package, `rollout`, `metrics`, `io`) | torch, SB3          |
| `controllers` | `controllers`                                                  | PyBullet, torch, SB3 |
| `agents`      | `agents`                                                       |                     |
| `application` | `fara_gym.cli`, `fara_gym.__main__`, `fara_gym.experiments.{reproduce,bench,figures,report}`, `scripts` | |

``analysis`` holds what every layer above needs to run and measure an episode and to
write results (the episode loop against ``fara_gym.protocols``, the metrics, atomic
files); the application layer (CLI, reproduction, benchmark, figures) lives in the
modules it names. ``tests/fara_gym/test_layers.py`` runs ``check`` on the source, lazy
(function-level) imports included, and shows that an upward import fails it.
"""

from __future__ import annotations

import ast
from pathlib import Path
from typing import NamedTuple

LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("core", ("fara_gym",)),
    ("analysis", ("fara_gym.experiments",)),
    ("controllers", ("controllers",)),
    ("agents", ("agents",)),
    ("application", ("fara_gym.cli", "fara_gym.__main__", "fara_gym.experiments.reproduce",
                     "fara_gym.experiments.bench", "fara_gym.experiments.figures",
                     "fara_gym.experiments.report", "scripts")),
)

# Third-party packages a layer must not import (top-level names).
FORBIDDEN: dict[str, tuple[str, ...]] = {
    "core": ("torch", "stable_baselines3", "sb3_contrib"),
    "analysis": ("torch", "stable_baselines3", "sb3_contrib"),
    "controllers": ("torch", "stable_baselines3", "sb3_contrib", "pybullet", "pybullet_data"),
}

# The top-level folders whose modules are scanned (tests may import anything).
SOURCE_ROOTS = ("fara_gym", "controllers", "agents", "scripts")
_RANK = {name: rank for rank, (name, _) in enumerate(LAYERS)}


class Violation(NamedTuple):
    module: str  # the importing module
    line: int
    imported: str  # the module (or third-party package) it imports
    reason: str

    def __str__(self) -> str:
        return f"{self.module}:{self.line} imports {self.imported}: {self.reason}"


def layer_of(module: str) -> str | None:
    """The layer of a project module (dotted name), or None if no entry names it."""
    best, best_len = None, -1
    for layer, prefixes in LAYERS:
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best_len:
                best, best_len = layer, len(prefix)
    return best


def source_modules(root: str | Path) -> dict[str, Path]:
    """Every module under ``SOURCE_ROOTS`` of the repository at ``root``: name -> file."""
    root, out = Path(root), {}
    for top in SOURCE_ROOTS:
        for path in sorted((root / top).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def _imports(tree: ast.AST, module: str, is_package: bool, known: set[str]):
    """(line, imported module) for every import statement anywhere in ``tree``."""
    package = module if is_package else module.rpartition(".")[0]
    for node in ast.walk(tree):  # every statement, also inside functions and `if TYPE_CHECKING:`
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: resolve against this module's package
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                yield node.lineno, sub if sub in known else base


def check(root: str | Path) -> list[Violation]:
    """Every import under ``root``'s source folders that breaks the table."""
    root = Path(root)
    modules = source_modules(root)
    known = set(modules)
    tops = {m.split(".")[0] for m in known}
    found = []
    for module, path in modules.items():
        layer = layer_of(module)
        if layer is None:
            found.append(Violation(module, 0, module, "module is in no layer of fara_gym.layers.LAYERS"))
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for line, imported in _imports(tree, module, path.name == "__init__.py", known):
            top = imported.split(".")[0]
            if top in tops:
                target = layer_of(imported)
                if target is None or _RANK[target] > _RANK[layer]:
                    found.append(Violation(module, line, imported,
                                           f"{layer} may not import {target or 'an unlisted module'} "
                                           "(layers import only downward)"))
            elif top in FORBIDDEN.get(layer, ()):
                found.append(Violation(module, line, imported, f"{layer} may not import {top}"))
    return found


# Underscored names that are public API of the standard library (namedtuple, sys).
_PUBLIC_UNDERSCORED = {"_fields", "_asdict", "_replace", "_make", "_field_defaults", "_getframe", "_exit"}


# Private attributes of third-party objects that a module must touch because the library
# offers no public way, each with its reason. Only these (module, attribute) pairs pass;
# every other read of another object's private attribute is a violation.
THIRD_PARTY_INTERNALS = {
    # SB3 keeps the observation and episode starts a rollout continues from in private
    # fields, and its VecEnv's seeding in _reset_seeds; an exact --resume must set them
    # (SB3's own load() and the RL Zoo do the same).
    ("agents.checkpoints", "_last_obs"): "SB3 model: the observation the next rollout starts from",
    ("agents.checkpoints", "_last_episode_starts"): "SB3 model: which envs start an episode",
    ("agents.checkpoints", "_last_original_obs"): "SB3 model: the unnormalised observation",
    ("agents.checkpoints", "_reset_seeds"): "SB3 VecEnv: forget the seeds of the first reset",
}


def _is_super_call(node: ast.AST) -> bool:
    return (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
            and node.func.id == "super")


def private_reads(root: str | Path) -> list[Violation]:
    """Every ``x._name`` in the source where ``x`` is not ``self`` or ``cls``: a module
    reading another object's private attribute instead of a public contract."""
    found = []
    for module, path in source_modules(root).items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and node.attr.startswith("_")
                    and not node.attr.startswith("__") and node.attr not in _PUBLIC_UNDERSCORED
                    and not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"))
                    and not _is_super_call(node.value)
                    and (module, node.attr) not in THIRD_PARTY_INTERNALS):
                found.append(Violation(module, node.lineno, f"{ast.unparse(node)}",
                                       "reads a private attribute of another object"))
    return found
