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
| `application` | `fara_app` (CLI, reproduce, bench, figures, report), `scripts`  |                     |

``analysis`` holds what every layer above needs to run and measure an episode and to
write results (the episode loop against ``fara_gym.protocols``, the metrics, atomic
files); the application layer (CLI, reproduction, benchmark, figures) is the ``fara_app``
package and the scripts. ``tests/fara_gym/test_layers.py`` runs ``check`` on the source,
lazy (function-level) imports included, and shows that an upward import fails it.

An import is any reference to a module that ``check`` can read off the source: import
statements, ``importlib.import_module``/``__import__``/``runpy.run_module`` of a constant
name, Gymnasium entry-point strings ``"pkg.mod:attr"``, and the imports inside
``exec``/``eval`` of a constant string (see ``_imports`` for what it cannot see). No
upward reference is allowed (``ALLOWED_UPWARD`` is empty). ``private_reads`` is the
companion check that no module uses another's private (single-underscore) names, and
``lazy_imports`` the check that an import sits inside a function only when it has to
(``LAZY_PACKAGES``, or a cycle that a module-level import would close).
"""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path
from typing import NamedTuple

LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("core", ("fara_gym",)),
    ("analysis", ("fara_gym.experiments",)),
    ("controllers", ("controllers",)),
    ("agents", ("agents",)),
    ("application", ("fara_app", "scripts")),
)

# Third-party packages a layer must not import (top-level names).
FORBIDDEN: dict[str, tuple[str, ...]] = {
    "core": ("torch", "stable_baselines3", "sb3_contrib"),
    "analysis": ("torch", "stable_baselines3", "sb3_contrib"),
    "controllers": ("torch", "stable_baselines3", "sb3_contrib", "pybullet", "pybullet_data"),
}

# The top-level folders whose modules are scanned (tests may import anything).
SOURCE_ROOTS = ("fara_gym", "controllers", "agents", "fara_app", "scripts")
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


# Calls whose first constant-string argument is a module name (``importlib.import_module``,
# however imported or aliased, ``__import__``, ``runpy.run_module``).
_IMPORT_CALLS = {"import_module", "__import__", "run_module"}
# A Gymnasium entry point / ``pkgutil.resolve_name`` string: "pkg.mod:attr".
_ENTRY_POINT = re.compile(r"^([A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*):[A-Za-z_][\w.]*$")

# Upward references the table allows, each exact (importing module, target module,
# attribute) of an entry-point string "target:attribute", with its reason: none. Each
# layer registers its own Gymnasium ids (``agents`` the agents' tasks), so nothing points
# up, by import or by string.
ALLOWED_UPWARD: dict[tuple[str, str, str], str] = {}


def _call_name(func: ast.AST) -> str | None:
    if isinstance(func, ast.Name):
        return func.id
    if isinstance(func, ast.Attribute):
        return func.attr
    return None


def _docstrings(tree: ast.AST) -> set[int]:
    """ids of the docstring constants of ``tree`` (prose, not references)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                out.add(id(body[0].value))
    return out


def _imports(tree: ast.AST, module: str, is_package: bool, known: set[str]):
    """(line, imported module, entry-point string or None) for every reference to a module
    anywhere in ``tree``: import statements (also inside functions and ``if TYPE_CHECKING:``),
    ``importlib.import_module("m")`` under any alias, ``__import__("m")``,
    ``runpy.run_module("m")``, every non-docstring string ``"pkg.mod:attr"`` (a Gymnasium
    ``entry_point=`` / ``vector_entry_point=``, also when it sits in a tuple that a loop
    passes to ``register``), and the imports inside ``exec``/``eval`` of a constant string.

    What it cannot see: a module name computed at run time (``import_module(name)`` with
    a variable, string concatenation), ``sys.modules[...]`` look-ups and writes, and
    ``exec``/``eval``/``compile`` of a non-constant string."""
    package = module if is_package else module.rpartition(".")[0]
    prose = _docstrings(tree)
    aliases = {"import_module", "__import__", "run_module"}
    for node in ast.walk(tree):  # `from importlib import import_module as im` binds `im`
        if isinstance(node, ast.ImportFrom) and node.module in ("importlib", "runpy", "builtins"):
            aliases |= {a.asname for a in node.names if a.name in _IMPORT_CALLS and a.asname}

    def resolve(level: int, base: str) -> str:
        if not level:
            return base
        anchor = package.split(".")[: len(package.split(".")) - level + 1]
        return ".".join(anchor + ([base] if base else []))

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name, None
        elif isinstance(node, ast.ImportFrom):
            base = resolve(node.level, node.module or "")
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                yield node.lineno, sub if sub in known else base, None
        elif isinstance(node, ast.Call):
            name = _call_name(node.func)
            first = node.args[0] if node.args else None
            if (name in aliases and isinstance(first, ast.Constant) and isinstance(first.value, str)):
                target = first.value
                level = len(target) - len(target.lstrip("."))
                if level:  # import_module("..m", "pkg"): relative to its package argument
                    anchor = _const_str(node.args[1] if len(node.args) > 1 else next(
                        (k.value for k in node.keywords if k.arg == "package"), None)) or package
                    parts = anchor.split(".")[: len(anchor.split(".")) - level + 1]
                    target = ".".join(parts + [target.lstrip(".")])
                yield node.lineno, target, None
            elif (name in ("exec", "eval") and isinstance(first, ast.Constant)
                  and isinstance(first.value, str)):
                try:
                    inner = ast.parse(first.value)
                except SyntaxError:
                    continue
                for _, imported, entry in _imports(inner, module, is_package, known):
                    yield node.lineno, imported, entry
        elif (isinstance(node, ast.Constant) and isinstance(node.value, str)
              and id(node) not in prose):
            match = _ENTRY_POINT.match(node.value)
            if match:
                yield node.lineno, match.group(1), node.value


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
        for line, imported, entry in _imports(tree, module, path.name == "__init__.py", known):
            top = imported.split(".")[0]
            if entry is not None and (module, *entry.split(":", 1)) in ALLOWED_UPWARD:
                continue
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
    # torch's own optimisers run their multi-tensor steps with these; no public call
    # applies an operation to a list of tensors in one go (agents.policies.ExactAdam,
    # Adam's numbers bit for bit).
    ("agents.policies", "_foreach_add_"): "torch: one in-place add over a list of tensors",
    ("agents.policies", "_foreach_lerp_"): "torch: one in-place lerp over a list of tensors",
    ("agents.policies", "_foreach_mul_"): "torch: one in-place multiply over a list of tensors",
    ("agents.policies", "_foreach_addcmul_"): "torch: one in-place addcmul over a list of tensors",
    ("agents.policies", "_foreach_sqrt"): "torch: one square root over a list of tensors",
    ("agents.policies", "_foreach_div_"): "torch: one in-place divide over a list of tensors",
    ("agents.policies", "_foreach_addcdiv_"): "torch: one in-place addcdiv over a list of tensors",
    ("agents.policies", "_foreach_copy_"): "torch: one in-place copy over a list of tensors",
    # ExactAdam skips Optimizer's profiling wrapper of step and zero_grad (a profiler
    # record and the step hooks) only when nothing would see it; torch has no public
    # query for a running profiler or for the registered optimizer step hooks.
    ("agents.policies", "_C"): "torch: the C extension, home of the profiler's state",
    ("agents.policies", "_autograd"): "torch._C: the autograd bindings (profiler state)",
    ("agents.policies", "_profiler_enabled"): "torch: whether an autograd profiler runs",
    ("agents.policies", "_global_optimizer_pre_hooks"): "torch: optimizer step pre hooks of all optimisers",
    ("agents.policies", "_global_optimizer_post_hooks"): "torch: optimizer step post hooks of all optimisers",
    ("agents.policies", "_optimizer_step_pre_hooks"): "torch optimiser: its own step pre hooks",
    ("agents.policies", "_optimizer_step_post_hooks"): "torch optimiser: its own step post hooks",
}


def _is_super_call(node: ast.AST) -> bool:
    return (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
            and node.func.id == "super")


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__") and name not in _PUBLIC_UNDERSCORED


def _own(node: ast.AST) -> bool:
    """``self``, ``cls`` or ``super()``: an object reading its own attributes."""
    return (isinstance(node, ast.Name) and node.id in ("self", "cls")) or _is_super_call(node)


def _const_str(node: ast.AST | None) -> str | None:
    return node.value if isinstance(node, ast.Constant) and isinstance(node.value, str) else None


def _private_refs(tree: ast.AST, module: str, is_package: bool, known: set[str]):
    """(line, text) for every reference in ``tree`` to another object's private name."""
    package = module if is_package else module.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):  # x._name
            if _private(node.attr) and not _own(node.value):
                yield node.lineno, node.attr, ast.unparse(node)
        elif isinstance(node, ast.ImportFrom):  # from m import _name
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            for alias in node.names:
                if _private(alias.name) and f"{base}.{alias.name}" not in known and base != module:
                    yield node.lineno, alias.name, f"from {base} import {alias.name}"
        elif isinstance(node, ast.Call):
            name = _call_name(node.func)
            args = node.args
            if name in ("getattr", "setattr", "hasattr", "delattr") and len(args) >= 2:
                attr = _const_str(args[1])
                if attr is not None and _private(attr) and not _own(args[0]):
                    yield node.lineno, attr, ast.unparse(node)
            elif name in ("attrgetter", "methodcaller"):
                for arg in args if name == "attrgetter" else args[:1]:
                    path = _const_str(arg) or ""
                    hit = next((part for part in path.split(".") if _private(part)), None)
                    if hit:
                        yield node.lineno, hit, ast.unparse(node)
        elif isinstance(node, ast.Subscript):  # vars(x)["_name"], x.__dict__["_name"]
            key, holder = _const_str(node.slice), node.value
            if key is None or not _private(key):
                continue
            if (isinstance(holder, ast.Call) and _call_name(holder.func) == "vars"
                    and holder.args and not _own(holder.args[0])):
                yield node.lineno, key, ast.unparse(node)
            elif (isinstance(holder, ast.Attribute) and holder.attr == "__dict__"
                  and not _own(holder.value)):
                yield node.lineno, key, ast.unparse(node)


def private_reads(root: str | Path) -> list[Violation]:
    """Every reference in the source to another object's or module's private (single
    underscore, not dunder) name: ``x._name`` where ``x`` is not ``self``/``cls``/``super()``,
    ``from m import _name`` from another module, ``getattr``/``setattr``/``hasattr``/``delattr``
    of a constant private name on another object, ``vars(x)["_name"]``,
    ``x.__dict__["_name"]``, ``operator.attrgetter("a._name")`` / ``methodcaller("_name")``:
    a module using another's internals instead of a public contract. Only the pairs of
    ``THIRD_PARTY_INTERNALS`` pass. Not seen: names computed at run time."""
    found = []
    modules = source_modules(root)
    known = set(modules)
    for module, path in modules.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for line, name, text in _private_refs(tree, module, path.name == "__init__.py", known):
            if (module, name) not in THIRD_PARTY_INTERNALS:
                found.append(Violation(module, line, text, "reads a private attribute of another object"))
    return found


# Packages imported inside functions on purpose, each with its reason: the optional extras
# (a core install has none of them, and the commands that do not need one must run
# without it) and PyBullet (``import fara_gym`` and the controllers stay free of the
# simulator, see tests/fara_gym/test_layers.py). A function-level import of a project
# module is needed only if a module-level one would bring one of these that the module
# does not already import, or close a cycle; the standard library is not checked.
LAZY_PACKAGES = {
    "torch": "rl extra; seconds to import",
    "stable_baselines3": "rl extra; imports torch",
    "sb3_contrib": "rl extra; imports torch",
    "rl_zoo3": "test extra",
    "tensorboard": "rl extra",
    "ray": "study extra",
    "yaml": "rl extra",
    "rich": "rl extra",
    "tqdm": "repro and rl extras",
    "matplotlib": "repro extra; a second to import",
    "numba": "fast extra; compiles on first use",
    "moviepy": "video extra",
    "mujoco": "the benchmark's peer env (gymnasium[mujoco]), not a dependency",
    "pybullet": "the simulator: imported only where an env is built",
    "pybullet_data": "the simulator's data",
}


def _module_level_imports(tree: ast.Module, module: str, is_package: bool, known: set[str]) -> set[str]:
    """What ``tree`` imports when it is imported: import statements outside functions
    (inside module-level ``if``/``try``/``with`` too), not in classes' methods."""
    inner: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            inner |= {id(n) for n in ast.walk(node) if n is not node}
    top = ast.Module(body=[n for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom))
                           and id(n) not in inner], type_ignores=[])
    return {imported for _, imported, entry in _imports(top, module, is_package, known) if entry is None}


def _with_parents(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[: i + 1]) for i in range(len(parts))]


def lazy_imports(root: str | Path, packages: tuple[str, ...] = ()) -> list[Violation]:
    """Every function-level import (in the modules under ``packages``, all if empty) that no
    reason keeps inside its function: of a third-party package not in ``LAZY_PACKAGES``, or
    of a project module whose module-level imports (transitively, parent packages
    included) neither come back to the importing module (a cycle) nor bring a
    ``LAZY_PACKAGES`` package that the importing module does not already import."""
    modules = source_modules(root)
    known = set(modules)
    trees = {m: ast.parse(p.read_text(encoding="utf-8"), filename=str(p)) for m, p in modules.items()}
    direct = {m: _module_level_imports(t, m, modules[m].name == "__init__.py", known)
              for m, t in trees.items()}
    closure: dict[str, set[str]] = {}

    def reach(module: str) -> set[str]:
        if module not in closure:
            closure[module] = set()  # a cycle among module-level imports ends here
            out = set()
            for imported in direct.get(module, ()):
                for name in _with_parents(imported):
                    out.add(name)
                    if name in known:
                        out |= reach(name)
            closure[module] = out
        return closure[module]

    def heavy(names: set[str]) -> set[str]:
        return {n.split(".")[0] for n in names} & set(LAZY_PACKAGES)

    tops = {m.split(".")[0] for m in known}
    stdlib = getattr(sys, "stdlib_module_names", frozenset())
    found = []
    for module, tree in trees.items():
        if packages and not any(module == p or module.startswith(p + ".") for p in packages):
            continue
        for func in (n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))):
            body = ast.Module(body=[n for n in ast.walk(func) if isinstance(n, (ast.Import, ast.ImportFrom))],
                              type_ignores=[])
            for line, imported, entry in _imports(body, module, modules[module].name == "__init__.py", known):
                top = imported.split(".")[0]
                if entry is not None or top in LAZY_PACKAGES or top in stdlib:
                    continue
                if top in tops:
                    brings = {n for name in _with_parents(imported) if name in known
                              for n in reach(name) | {name}}
                    if module in brings or heavy(brings) - heavy(reach(module)):
                        continue
                found.append(Violation(module, line, imported,
                                       "imported inside a function for no reason (LAZY_PACKAGES, or a cycle)"))
    return sorted(set(found), key=lambda v: (v.module, v.line, v.imported))
