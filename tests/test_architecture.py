"""The layer rules of docs/ARCHITECTURE.md: which modules may import which, and module sizes."""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = SRC / "singleshot6d"
MAX_LINES = 450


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
#: Module-level imports only (what `--help` loads).
TOP_LEVEL = {name: {m for m in _imports(path, top_level=True) if m in MODULES} - {name} for name, path in MODULES.items()}


def _under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def _violations(importers: str, forbidden: tuple[str, ...], allowed: tuple[str, ...] = ()) -> list[str]:
    return sorted(f"{mod} imports {dep}" for mod, deps in GRAPH.items() if _under(mod, importers)
                  for dep in deps for f in forbidden if _under(dep, f) and not _under(dep, importers)
                  and not any(_under(dep, a) for a in allowed))


#: The layers, lowest first (docs/ARCHITECTURE.md): a module imports only its own layer and those below.
#: geometry and metrics sit at the top of the package (their names are public) but belong to the core.
LAYERS = [
    ("core", ("singleshot6d.geometry", "singleshot6d.metrics", "singleshot6d.core")),
    ("model", ("singleshot6d.model",)),
    ("pose", ("singleshot6d.pose",)),
    ("data", ("singleshot6d.data",)),
    ("capture", ("singleshot6d.capture",)),
    ("evaluation", ("singleshot6d.evaluation",)),
    ("training", ("singleshot6d.training",)),
    ("predict", ("singleshot6d.predict",)),
    ("tasks", ("singleshot6d.tasks",)),
    ("benchmarks", ("singleshot6d.benchmarks",)),
    ("entry", ("singleshot6d.cli", "singleshot6d")),
]
#: Layers side by side: neither imports the other.
SIBLINGS = [("training", "predict")]


def _layer(name: str) -> int:
    """The index in LAYERS of ``name`` (-1: none); the package itself stands for no submodule."""
    return next((i for i, (_, prefixes) in enumerate(LAYERS)
                 if any(name == p or (p != "singleshot6d" and name.startswith(p + ".")) for p in prefixes)), -1)


RULES = [
    # (importers, modules they must not import[, the exceptions]), finer than the layers
    ("singleshot6d.training.loss", ("singleshot6d.data", "singleshot6d.pose", "singleshot6d.metrics",
                                    "singleshot6d.training.module")),
    ("singleshot6d.model.anchors", ("singleshot6d.training", "singleshot6d.pose")),
    ("singleshot6d.pose.decode", ("singleshot6d.metrics", "singleshot6d.core.detection")),
    ("singleshot6d.core.lm", ("singleshot6d",)),
    ("singleshot6d.core.raster", ("singleshot6d",)),
    ("singleshot6d.model.head", ("singleshot6d",)),
    ("singleshot6d.core.hardware", ("singleshot6d",)),
    ("singleshot6d.core.errors", ("singleshot6d",)),
    ("singleshot6d.core.resolvers", ("singleshot6d",), ("singleshot6d.core.families",)),
    ("singleshot6d.core.families", ("singleshot6d",)),
    ("singleshot6d.training.budget", ("singleshot6d",)),
    ("singleshot6d.training.resume", ("singleshot6d",)),
    ("singleshot6d.training.trainer", ("singleshot6d.data", "singleshot6d.model", "singleshot6d.training.module")),
]


def test_every_module_has_a_layer():
    assert all(_layer(name) >= 0 for name in MODULES)
    assert _layer("singleshot6d.metrics") == 0 and _layer("singleshot6d.cli") == len(LAYERS) - 1


@pytest.mark.parametrize("layer", range(len(LAYERS)), ids=[name for name, _ in LAYERS])
def test_layers_import_only_downwards(layer):
    upward = sorted(f"{mod} imports {dep}" for mod, deps in GRAPH.items() if _layer(mod) == layer
                    for dep in deps if _layer(dep) > layer and not _is_package_of(dep, mod))
    assert upward == []


@pytest.mark.parametrize("first, second", SIBLINGS)
def test_sibling_layers_do_not_import_each_other(first, second):
    index = {name: i for i, (name, _) in enumerate(LAYERS)}
    between = sorted(f"{mod} imports {dep}" for mod, deps in GRAPH.items() for dep in deps
                     if {_layer(mod), _layer(dep)} == {index[first], index[second]})
    assert between == []


def test_the_graph_is_read():
    assert "singleshot6d.predict.cli" in MODULES and "singleshot6d.tasks.train" in MODULES
    assert "singleshot6d.model.checkpoint" in GRAPH["singleshot6d.predict.models"]
    assert "singleshot6d.model.head" in GRAPH["singleshot6d.training.loss"]
    assert "singleshot6d.data.records" in GRAPH["singleshot6d.training.module"]  # a lazy import is read too


def test_geometry_imports_only_its_pose_refinement():
    assert GRAPH["singleshot6d.geometry"] <= {"singleshot6d.core", "singleshot6d.core.lm"}


@pytest.mark.parametrize("rule", RULES, ids=[r[0] for r in RULES])
def test_import_direction(rule):
    assert _violations(*rule) == []


#: The entry points inside the package: singleshot6d.cli (train.py, eval.py, predict.py and the console
#: script call it); it imports the tasks inside the task functions only.
ENTRY_POINTS = ("singleshot6d.cli",)


def test_only_the_entry_points_import_the_tasks():
    users = sorted(m for m, deps in GRAPH.items() if not _under(m, "singleshot6d.tasks")
                   and m not in ENTRY_POINTS and any(_under(d, "singleshot6d.tasks") for d in deps))
    assert users == []
    assert not any(_under(d, "singleshot6d.tasks") for d in TOP_LEVEL["singleshot6d.cli"])  # --help stays light


@pytest.mark.parametrize("light", ["singleshot6d.cli", "singleshot6d.core.errors", "singleshot6d.core.resolvers"])
def test_the_entry_modules_import_only_light_project_modules(light):
    assert TOP_LEVEL[light] <= {"singleshot6d", "singleshot6d.core", "singleshot6d.core.errors", "singleshot6d.core.resolvers",
                                "singleshot6d.core.families"}


def test_no_import_cycles_lazy_imports_included():
    state: dict[str, int] = {}
    cycle: list[str] = []

    def visit(node: str, path: list[str]) -> bool:
        state[node] = 1
        for dep in sorted(GRAPH[node]):
            if _is_package_of(dep, node):
                continue  # a submodule importing its own package's names
            if state.get(dep) == 1:
                cycle.extend(path[path.index(dep):] + [dep] if dep in path else [node, dep])
                return True
            if state.get(dep) is None and visit(dep, path + [dep]):
                return True
        state[node] = 2
        return False

    for name in sorted(GRAPH):
        if state.get(name) is None and visit(name, [name]):
            break
    assert cycle == []


def _is_package_of(package: str, module: str) -> bool:
    return MODULES[package].name == "__init__.py" and module.startswith(package + ".")


def test_the_input_size_is_resolved_in_one_place():
    """Fallbacks such as ``test_size or input_size`` live in model.yolo.resolve_input_size alone."""
    fallback = re.compile(r"(test_size|input_size)\W*\s+or\b")
    found = sorted(f"{name}:{number}" for name, path in MODULES.items() if name != "singleshot6d.model.yolo"
                   for number, line in enumerate(path.read_text().splitlines(), 1) if fallback.search(line))
    assert found == []


@pytest.mark.parametrize("name", sorted(MODULES))
def test_module_size(name):
    lines = len(MODULES[name].read_text().splitlines())
    assert lines <= MAX_LINES, f"{name} has {lines} lines (at most {MAX_LINES})"
