"""The house as docs/architecture.md draws it: layers that import only downwards, no
import cycles, no module over 700 lines, no ``_private`` name taken from another module."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import armrl

PACKAGE = Path(armrl.__file__).resolve().parent
# the layers, low to high; packages of one layer do not import each other
LAYERS = (
    ("errors",),
    ("config", "jit"),
    ("model",),
    ("sim",),
    ("envs", "learn"),
    ("train", "sb3"),
    ("viz", "tools"),
    ("cli",),
)
RANK = {name: rank for rank, names in enumerate(LAYERS) for name in names}
MAX_LINES = 700


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


MODULES = _modules()


def _imports(name: str, path: Path) -> list[tuple[str, list[str]]]:
    """``(module, names)`` of every armrl import in the file (at any depth)."""
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [(a.name, []) for a in node.names if a.name.startswith("armrl")]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            if base.startswith("armrl"):
                names = [a.name for a in node.names]
                subs = [f"{base}.{n}" for n in names if f"{base}.{n}" in MODULES]
                rest = [n for n in names if f"{base}.{n}" not in MODULES]
                if rest or not subs:  # ``from armrl.sim import laws`` imports a submodule only
                    out.append((base, rest))
                out += [(sub, []) for sub in subs]
    return out


def _layer(name: str) -> str | None:
    parts = name.split(".")
    return parts[1] if len(parts) > 1 else None


GRAPH = {
    name: {m for m, _ in _imports(name, path) if m in MODULES and m != name}
    for name, path in MODULES.items()
}


def test_every_package_has_a_layer():
    assert {_layer(name) for name in MODULES} - {None} <= set(RANK)


@pytest.mark.parametrize("name", sorted(n for n in MODULES if n != "armrl"))
def test_a_layer_imports_only_the_layers_below_it(name):
    mine = _layer(name)
    for other in GRAPH[name]:
        theirs = _layer(other)
        if theirs == mine:
            continue
        assert theirs is not None, f"{name} imports the top-level package"
        assert RANK[theirs] < RANK[mine], f"{name} ({mine}) imports {other} ({theirs})"


def test_no_import_cycles():
    state: dict[str, int] = {}

    def visit(node: str, trail: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(GRAPH[node]):
            if state.get(nxt) == 1:
                cycle = trail[trail.index(nxt) :] + [nxt] if nxt in trail else [node, nxt]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if nxt not in state:
                visit(nxt, trail + [nxt])
        state[node] = 2

    for name in sorted(GRAPH):
        if name not in state:
            visit(name, [name])


@pytest.mark.parametrize("name", sorted(MODULES))
def test_modules_are_short(name):
    lines = len(MODULES[name].read_text().splitlines())
    assert lines <= MAX_LINES, f"{MODULES[name]} has {lines} lines"


@pytest.mark.parametrize("name", sorted(MODULES))
def test_no_private_names_from_other_modules(name):
    path = MODULES[name]
    tree = ast.parse(path.read_text())
    aliases = {}
    for module, names in _imports(name, path):
        private = [n for n in names if n.startswith("_") and n != "__version__"]
        assert not private, f"{name} imports {private} from {module}"
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("armrl"):
            for a in node.names:
                if f"{node.module}.{a.name}" in MODULES:
                    aliases[a.asname or a.name] = f"{node.module}.{a.name}"
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("armrl") and a.asname:
                    aliases[a.asname] = a.name
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name)
            and node.value.id in aliases
            and node.attr.startswith("_")
        ):
            pytest.fail(f"{name} uses {aliases[node.value.id]}.{node.attr}")
