"""The package's layers, read from the source: every import (top-level, inside functions,
under TYPE_CHECKING) of the lower layers stays inside what they may use.

- ``navrl.errors`` uses nothing of navrl; ``navrl.outputs`` (writing user-named files) only errors;
  ``navrl.config`` (the settings) only errors.
- ``navrl.sim`` (the simulator), ``navrl.learners`` (the algorithms) and ``navrl.store``
  (persistence) use errors, config and themselves, never each other nor anything above them
  (recording, pictures, train, evaluate, checkpoints, export, compare, cli).
- ``navrl.control`` (optimal control on plant models) uses errors and config; the learners may
  use it (iLQR is a run like a learned policy), nothing below them.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import navrl

PACKAGE = Path(navrl.__file__).parent
ALLOWED = {
    "navrl.errors": set(),
    "navrl.outputs": {"navrl.errors"},
    "navrl.config": {"navrl.errors"},
    "navrl.sim": {"navrl.sim", "navrl.errors", "navrl.config"},
    "navrl.learners": {"navrl.learners", "navrl.control", "navrl.errors", "navrl.config"},
    "navrl.control": {"navrl.control", "navrl.errors", "navrl.config"},
    "navrl.store": {"navrl.store", "navrl.errors", "navrl.config"},
}


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(path: Path) -> set[str]:
    """Every navrl module ``path`` imports, wherever the import statement is."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: from . import x
                here = module_name(path)
                package = here if path.name == "__init__.py" else here.rpartition(".")[0]
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                name = ".".join([*base, node.module] if node.module else base)
            else:
                name = node.module or ""
            found.add(name)
    return {name for name in found if name == "navrl" or name.startswith("navrl.")}


def layer_of(module: str) -> str | None:
    for layer in sorted(ALLOWED, key=len, reverse=True):
        if module == layer or module.startswith(layer + "."):
            return layer
    return None


def in_layer(module: str, layers: set[str]) -> bool:
    return any(module == layer or module.startswith(layer + ".") for layer in layers)


SOURCES = sorted(p for p in PACKAGE.rglob("*.py") if layer_of(module_name(p)) is not None)


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: module_name(p))
def test_a_lower_layer_imports_only_what_it_may(path: Path) -> None:
    layer = layer_of(module_name(path))
    # `from navrl import __version__` (the package's own metadata) is allowed everywhere
    bad = sorted(m for m in imports_of(path) if m != "navrl" and not in_layer(m, ALLOWED[layer]))
    assert not bad, f"{module_name(path)} ({layer}) imports {bad}"


def test_the_check_sees_lazy_and_type_checking_imports(tmp_path: Path) -> None:
    source = tmp_path / "mod.py"
    source.write_text(
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from navrl.store import Store\n"
        "def f():\n    import navrl.train\n    from navrl.learners.dqn import DQN\n"
    )
    assert imports_of(source) == {"navrl.store", "navrl.train", "navrl.learners.dqn"}


def test_the_registry_declares_every_algorithm_the_config_knows() -> None:
    from navrl.config import ALGORITHM_ACTIONS
    from navrl.learners.registry import ALGORITHMS

    assert {name: a.action for name, a in ALGORITHMS.items()} == ALGORITHM_ACTIONS
    from navrl.config import PLANNING_ALGORITHMS

    assert {name for name, a in ALGORITHMS.items() if a.plans} == PLANNING_ALGORITHMS


def test_only_the_registry_branches_on_the_algorithm() -> None:
    import re

    branch = re.compile(r"algo == |algo != |isinstance\(.*\b(DQN|TD3)\)")
    found = [
        f"{path.relative_to(PACKAGE)}:{n}"
        for path in PACKAGE.rglob("*.py")
        if path.name != "registry.py"
        for n, line in enumerate(path.read_text().splitlines(), 1)
        if branch.search(line)
    ]
    assert not found, found
