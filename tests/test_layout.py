"""The package's layout: what a module may import from another.

Two kinds of private names, as in JAX (``jax._src`` serves every subpackage of jax):
- a private module ``pkg._mod`` belongs to ``pkg`` and everything inside it;
- a private name ``pkg.mod._name`` belongs to ``mod``'s own package ``pkg``: its sibling
  modules may use it, no other package (not even a subpackage) may.

The check reads every module's source (``ast``): ``from … import _x``, ``from
pkg._mod import x``, and ``module._x`` attribute reads through an imported module.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "ihm_jax"


def _module(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _package(path: Path) -> str:
    name = _module(path)
    return name if path.name == "__init__.py" else name.rpartition(".")[0]


def _is_package(name: str) -> bool:
    return (ROOT.parent / Path(*name.split("."))).is_dir()


def _is_module(name: str) -> bool:
    p = ROOT.parent / Path(*name.split("."))
    return p.is_dir() or p.with_suffix(".py").exists()


def _private(part: str) -> bool:
    return part.startswith("_") and not part.startswith("__")


def _crossing(target: str, here: str) -> bool:
    """Whether the dotted ``target`` (a module or a name in one) is private to a
    package that ``here`` (the importing module's package) may not reach into."""
    parts = target.split(".")
    for i, part in enumerate(parts):
        if not _private(part):
            continue
        owner = ".".join(parts[:i])
        if _is_module(".".join(parts[: i + 1])):  # a private module: its package's
            return not (here == owner or here.startswith(owner + "."))
        container = owner if _is_package(owner) else owner.rpartition(".")[0]
        return here != container  # a private name: its module's package only
    return False


def private_crossings() -> list[str]:
    found = []
    for path in sorted(ROOT.rglob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        here = _package(path)
        modules: dict[str, str] = {}  # local name → imported ihm_jax module
        for node in ast.walk(tree):
            if not isinstance(node, ast.ImportFrom):
                continue
            if node.level:
                base = here.split(".")[: len(here.split(".")) - (node.level - 1)]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            if not source.startswith("ihm_jax"):
                continue
            for alias in node.names:
                target = f"{source}.{alias.name}"
                if _crossing(target, here):
                    found.append(f"{path.relative_to(ROOT.parent)}:{node.lineno} {target}")
                if _is_module(target):
                    modules[alias.asname or alias.name] = target
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Attribute)
                and isinstance(node.value, ast.Name)
                and node.value.id in modules
                and _crossing(f"{modules[node.value.id]}.{node.attr}", here)
            ):
                target = f"{modules[node.value.id]}.{node.attr}"
                found.append(f"{path.relative_to(ROOT.parent)}:{node.lineno} {target}")
    return found


def test_no_module_imports_a_private_name_from_another_package():
    assert private_crossings() == []


def test_the_layout_check_finds_what_it_should():
    """The rule on the cases that motivated it (these crossings existed)."""
    assert _crossing("ihm_jax.io._atomic", "ihm_jax.design")
    assert _crossing("ihm_jax.planner._torque_segments", "ihm_jax.design")
    assert _crossing("ihm_jax.hand.plan3d._support_plans", "ihm_jax.skills")
    assert _crossing("ihm_jax.plots._plan.svaj_curves", "ihm_jax.sim")  # a private module
    assert not _crossing("ihm_jax.plots._plan.svaj_curves", "ihm_jax.plots")
    assert not _crossing("ihm_jax._devices.TunedJit", "ihm_jax.opt")  # the root's module
    assert not _crossing("ihm_jax.opt._ipm.advance", "ihm_jax.opt")
    assert not _crossing("ihm_jax.planner._n_steps", "ihm_jax")  # a sibling


def raw_status_comparisons() -> list[str]:
    """``status == 0``-like comparisons: a status or verdict (``st``) against an int
    literal."""
    found = []
    for path in sorted(ROOT.rglob("*.py")):
        source = path.read_text()
        for node in ast.walk(ast.parse(source, str(path))):
            if not isinstance(node, ast.Compare):
                continue
            sides = [node.left, *node.comparators]
            named = any(
                re.search(r"status|verdict|\bst\b", ast.get_source_segment(source, side) or "")
                for side in sides
            )
            literal = any(
                isinstance(v := (s.operand if isinstance(s, ast.UnaryOp) else s), ast.Constant)
                and type(v.value) is int
                for s in sides
            )
            if named and literal:
                found.append(f"{path.relative_to(ROOT.parent)}:{node.lineno}")
    return found


def test_statuses_are_compared_by_enum_member():
    assert raw_status_comparisons() == []
