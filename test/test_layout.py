"""The package layout: dependencies run one way, and only clutch_ros.ros imports rclpy."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "clutch_ros"

# package -> the clutch_ros packages its modules may import (besides itself and the version)
ALLOWED: dict[str, set[str]] = {
    "core": set(),
    "plant": {"core"},
    "mpc": {"core", "plant"},
    "control": {"core", "plant", "mpc"},
    "estimation": {"core", "plant"},
    "bag": {"core"},
    "analysis": {"core", "plant", "mpc", "control", "estimation", "bag"},
    "experiments": {"core", "plant", "mpc", "control", "estimation", "bag", "analysis"},
    "ros": {"core", "plant", "mpc", "control", "estimation", "bag", "analysis"},
}
TOP_LEVEL = {"__init__", "__main__", "cli"}


def _modules() -> list[Path]:
    return sorted(PACKAGE.rglob("*.py"))


def _imports(path: Path) -> list[tuple[str, int]]:
    """Absolute names this module imports (relative imports resolved), with their line numbers."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = ".".join(path.relative_to(PACKAGE.parent).with_suffix("").parts[:-1])
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            found.append((module, node.lineno))
            found += [(f"{module}.{alias.name}", node.lineno) for alias in node.names]
    return found


def _layer(name: str) -> str | None:
    parts = name.split(".")
    if parts[0] != "clutch_ros" or len(parts) < 2 or parts[1] in TOP_LEVEL or parts[1] == "__version__":
        return None
    return parts[1]


def test_every_module_belongs_to_a_layer() -> None:
    for path in _modules():
        parts = path.relative_to(PACKAGE).parts
        assert (len(parts) == 1 and path.stem in TOP_LEVEL) or parts[0] in ALLOWED, path


@pytest.mark.parametrize("layer", sorted(ALLOWED))
def test_dependencies_run_one_way(layer: str) -> None:
    wrong = []
    for path in sorted((PACKAGE / layer).rglob("*.py")):
        for name, line in _imports(path):
            target = _layer(name)
            if target is not None and target != layer and target not in ALLOWED[layer]:
                wrong.append(f"{path.relative_to(PACKAGE.parent)}:{line} imports {name}")
    assert not wrong, "\n".join(wrong)


def test_only_the_ros_layer_imports_rclpy() -> None:
    wrong = [f"{path.relative_to(PACKAGE.parent)}:{line}" for path in _modules()
             if path.relative_to(PACKAGE).parts[0] != "ros"
             for name, line in _imports(path) if name.split(".")[0] == "rclpy"]
    assert not wrong, wrong


def test_modules_of_a_package_import_no_private_name_of_another_module() -> None:
    wrong = []
    for path in _modules():
        for name, line in _imports(path):
            module, _, attr = name.rpartition(".")
            if module.startswith("clutch_ros") and attr.startswith("_") and not attr.startswith("__") \
                    and module != ".".join(path.relative_to(PACKAGE.parent).with_suffix("").parts):
                wrong.append(f"{path.relative_to(PACKAGE.parent)}:{line} imports {name}")
    assert not wrong, "\n".join(wrong)


def test_every_package_says_what_lives_there_and_what_it_may_import() -> None:
    for package in sorted(name for name in ALLOWED if (PACKAGE / name).is_dir()):
        doc = ast.get_docstring(ast.parse((PACKAGE / package / "__init__.py").read_text()))
        assert doc and "May import" in doc, package


def test_no_two_modules_import_each_other_in_a_circle() -> None:
    graph: dict[str, set[str]] = {}
    names = {".".join(p.relative_to(PACKAGE.parent).with_suffix("").parts).removesuffix(".__init__")
             for p in _modules()}
    for path in _modules():
        me = ".".join(path.relative_to(PACKAGE.parent).with_suffix("").parts).removesuffix(".__init__")
        graph[me] = {name for name, _ in _imports(path) if name in names and name != me
                     and not me.startswith(name + ".")}  # a module may import its own package's face
    circles = []

    def visit(node: str, stack: list[str], done: set[str]) -> None:
        for nxt in sorted(graph.get(node, ())):
            if nxt in stack:
                circle = stack[stack.index(nxt):] + [nxt]
                if not graph_is_package_face(circle):
                    circles.append(" -> ".join(circle))
            elif nxt not in done:
                visit(nxt, stack + [nxt], done)
        done.add(node)

    def graph_is_package_face(circle: list[str]) -> bool:
        """A package's __init__ re-exporting its own modules is not a circle between concepts."""
        return any(all(m == face or m.startswith(face + ".") for m in circle) and face in circle
                   for face in circle if any(m.startswith(face + ".") for m in circle))

    done: set[str] = set()
    for module in sorted(graph):
        visit(module, [module], done)
    assert not circles, "\n".join(sorted(set(circles)))
