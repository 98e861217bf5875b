"""The layer rules of docs/ARCHITECTURE.md: which modules may import which, and module sizes."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = SRC / "singleshot6d"
MAX_LINES = 600


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path, top_level: bool = False) -> set[str]:
    """Every singleshot6d module that ``path`` imports, at module level or (unless ``top_level``) inside
    functions."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    tree = ast.parse(path.read_text())
    for node in (tree.body if top_level else ast.walk(tree)):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            found.add(module)
            found.update(f"{module}.{a.name}" for a in node.names)  # `from pkg import submodule`
    return {m for m in found if m == "singleshot6d" or m.startswith("singleshot6d.")}


MODULES = {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}
GRAPH = {name: {m for m in _imports(path) if m in MODULES} - {name} for name, path in MODULES.items()}
#: Module-level imports only (a lazy import inside a function may point back up, as model.yolo's of darknet).
TOP_LEVEL = {name: {m for m in _imports(path, top_level=True) if m in MODULES} - {name} for name, path in MODULES.items()}


def _under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def _violations(importers: str, forbidden: tuple[str, ...]) -> list[str]:
    return sorted(f"{mod} imports {dep}" for mod, deps in GRAPH.items() if _under(mod, importers)
                  for dep in deps for f in forbidden if _under(dep, f) and not _under(dep, importers))


RULES = [
    # (importers, modules they must not import)
    ("singleshot6d.predict", ("singleshot6d.module", "singleshot6d.tasks")),
    ("singleshot6d.data", ("singleshot6d.loss", "singleshot6d.decode", "singleshot6d.module", "singleshot6d.metrics",
                           "singleshot6d.pipeline", "singleshot6d.checkpoint", "singleshot6d.predict",
                           "singleshot6d.tasks", "singleshot6d.config", "singleshot6d.anchors")),
    ("singleshot6d.loss", ("singleshot6d.decode", "singleshot6d.module", "singleshot6d.pipeline", "singleshot6d.metrics")),
    ("singleshot6d.decode", ("singleshot6d.loss", "singleshot6d.module", "singleshot6d.data", "singleshot6d.metrics")),
    ("singleshot6d.anchors", ("singleshot6d.loss", "singleshot6d.decode", "singleshot6d.module")),
    ("singleshot6d.model", ("singleshot6d.data", "singleshot6d.loss", "singleshot6d.decode", "singleshot6d.module",
                            "singleshot6d.geometry", "singleshot6d.metrics", "singleshot6d.checkpoint")),
    ("singleshot6d.geometry", ("singleshot6d",)),
    ("singleshot6d.raster", ("singleshot6d",)),
    ("singleshot6d.model.head", ("singleshot6d",)),
    ("singleshot6d.metrics", ("singleshot6d.data", "singleshot6d.loss", "singleshot6d.decode", "singleshot6d.module",
                              "singleshot6d.model")),
    ("singleshot6d.checkpoint", ("singleshot6d.module", "singleshot6d.tasks", "singleshot6d.predict",
                                 "singleshot6d.data", "singleshot6d.loss")),
    ("singleshot6d.pipeline", ("singleshot6d.module", "singleshot6d.tasks", "singleshot6d.predict", "singleshot6d.loss",
                               "singleshot6d.data")),
    ("singleshot6d.module", ("singleshot6d.tasks", "singleshot6d.predict", "singleshot6d.config")),
    ("singleshot6d.config", ("singleshot6d.module", "singleshot6d.tasks", "singleshot6d.predict")),
    ("singleshot6d.export", ("singleshot6d.module", "singleshot6d.tasks", "singleshot6d.predict", "singleshot6d.data")),
    ("singleshot6d.quantize", ("singleshot6d.module", "singleshot6d.tasks", "singleshot6d.predict", "singleshot6d.data")),
    ("singleshot6d.hardware", ("singleshot6d",)),
    ("singleshot6d.budget", ("singleshot6d",)),
    ("singleshot6d.resume", ("singleshot6d",)),
    ("singleshot6d.resolvers", ("singleshot6d",)),
    ("singleshot6d.errors", ("singleshot6d",)),
    ("singleshot6d.trainer", ("singleshot6d.module", "singleshot6d.tasks", "singleshot6d.predict", "singleshot6d.data",
                              "singleshot6d.config")),
]


def test_the_graph_is_read():
    assert "singleshot6d.predict.cli" in MODULES and "singleshot6d.tasks.train" in MODULES
    assert "singleshot6d.checkpoint" in GRAPH["singleshot6d.predict.backends"]
    assert "singleshot6d.model.head" in GRAPH["singleshot6d.loss"]


@pytest.mark.parametrize("importers, forbidden", RULES, ids=[r[0] for r in RULES])
def test_import_direction(importers, forbidden):
    assert _violations(importers, forbidden) == []


#: The entry points inside the package: singleshot6d.cli (train.py, eval.py, predict.py and the console
#: script call it); it imports the tasks inside the task functions only.
ENTRY_POINTS = ("singleshot6d.cli",)


def test_only_the_entry_points_import_the_tasks():
    users = sorted(m for m, deps in GRAPH.items() if not _under(m, "singleshot6d.tasks")
                   and m not in ENTRY_POINTS and any(_under(d, "singleshot6d.tasks") for d in deps))
    assert users == []
    assert not any(_under(d, "singleshot6d.tasks") for d in TOP_LEVEL["singleshot6d.cli"])  # --help stays light


@pytest.mark.parametrize("light", ["singleshot6d.cli", "singleshot6d.errors", "singleshot6d.resolvers"])
def test_the_entry_modules_import_only_light_project_modules(light):
    assert TOP_LEVEL[light] <= {"singleshot6d", "singleshot6d.errors", "singleshot6d.resolvers"}


def test_no_import_cycles_at_module_level():
    state: dict[str, int] = {}
    cycle: list[str] = []

    def visit(node: str, path: list[str]) -> bool:
        state[node] = 1
        for dep in sorted(TOP_LEVEL[node]):
            if _is_package_of(dep, node):
                continue  # a submodule importing its own package's names
            if state.get(dep) == 1:
                cycle.extend(path[path.index(dep):] + [dep] if dep in path else [node, dep])
                return True
            if state.get(dep) is None and visit(dep, path + [dep]):
                return True
        state[node] = 2
        return False

    for name in sorted(TOP_LEVEL):
        if state.get(name) is None and visit(name, [name]):
            break
    assert cycle == []


def _is_package_of(package: str, module: str) -> bool:
    return MODULES[package].name == "__init__.py" and module.startswith(package + ".")


@pytest.mark.parametrize("name", sorted(MODULES))
def test_module_size(name):
    lines = len(MODULES[name].read_text().splitlines())
    assert lines <= MAX_LINES, f"{name} has {lines} lines (at most {MAX_LINES})"
