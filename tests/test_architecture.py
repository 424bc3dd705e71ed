"""The layer rule of docs/architecture.md, read from the source: a module imports mdann modules of
its own floor or of floors below it, never above, and the import graph has no cycle. Imports inside
functions count too: a deferred import is still a dependency."""

import ast
import sys
from pathlib import Path

SOURCE = Path(__file__).resolve().parents[1] / "src"

FLOORS = (  # lowest first; keep in step with docs/architecture.md
    ("mdann.errors", "mdann._version", "mdann.catalog", "mdann.config", "mdann.paper", "mdann.runtime", "mdann._params",
     "mdann._memory", "mdann._io", "mdann.workers", "mdann.ray_executor", "mdann.provenance", "mdann.results"),
    ("mdann.mechanics",),
    ("mdann.simulate", "mdann.systems", "mdann.systems.base", "mdann.systems.pendulums", "mdann.systems.mast",
     "mdann.systems.from_file",
     "mdann.rollout"),
    ("mdann.models", "mdann.models.base", "mdann.models.nets", "mdann.models.black_box", "mdann.models.lagrangian",
     "mdann.data", "mdann.measured"),
    ("mdann.checkpoint", "mdann.windows"),
    ("mdann.train", "mdann.control", "mdann.metrics"),
    ("mdann.runs", "mdann.figures", "mdann.tensorboard_export"),
    ("mdann.experiments",),
    ("mdann.report", "mdann.claims"),
    ("mdann.reproduce",),
    ("mdann.cli", "mdann.__main__", "mdann"),
)


def module_name(path: Path) -> str:
    parts = list(path.relative_to(SOURCE).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(path: Path) -> set[str]:
    """The mdann modules ``path`` imports anywhere in its body (``from mdann import x`` names module mdann.x
    when x is a module, else the package itself)."""
    modules = {module_name(p) for p in (SOURCE / "mdann").rglob("*.py")}
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "mdann":
            for alias in node.names:
                candidate = f"{node.module}.{alias.name}"
                found.add(candidate if candidate in modules else node.module)
        elif isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names if alias.name.split(".")[0] == "mdann")
    return found - {module_name(path)}


def import_graph() -> dict[str, set[str]]:
    return {module_name(path): imported_modules(path) for path in sorted((SOURCE / "mdann").rglob("*.py"))}


def test_every_module_has_a_floor():
    floor_modules = [module for floor in FLOORS for module in floor]
    assert len(floor_modules) == len(set(floor_modules))
    assert set(import_graph()) == set(floor_modules)


def upward_imports(graph: dict[str, set[str]], floors=FLOORS) -> list[str]:
    floor_of = {module: level for level, floor in enumerate(floors) for module in floor}
    return [
        f"{module} (floor {floor_of[module]}) imports {target} (floor {floor_of[target]})"
        for module, targets in graph.items()
        for target in sorted(targets)
        if floor_of[target] > floor_of[module]
    ]


def first_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of ``graph`` as a path that returns to its start, or None."""
    finished: set[str] = set()

    def visit(module: str, path: tuple[str, ...]) -> list[str] | None:
        if module in path:
            return [*path[path.index(module):], module]
        if module in finished:
            return None
        for target in sorted(graph.get(module, ())):
            if (cycle := visit(target, (*path, module))) is not None:
                return cycle
        finished.add(module)
        return None

    return next((cycle for module in graph if (cycle := visit(module, ())) is not None), None)


def test_no_module_imports_from_a_floor_above_its_own():
    assert upward_imports(import_graph()) == []


def test_the_import_graph_has_no_cycle():
    # the package face imports its submodules lazily and they import `mdann.<module>`, never the face
    graph = {module: targets - {"mdann"} for module, targets in import_graph().items()}
    assert first_cycle(graph) is None


def test_the_checks_catch_an_upward_import_and_a_cycle(tmp_path, monkeypatch):
    """The checker itself, on a fabricated package: the ground floor importing the runner, which imports it."""
    package = tmp_path / "mdann"
    package.mkdir()
    (package / "errors.py").write_text("def later():\n    from mdann.reproduce import reproduce\n")
    (package / "reproduce.py").write_text("import mdann.errors\n")
    monkeypatch.setattr(sys.modules[__name__], "SOURCE", tmp_path)
    graph = import_graph()
    assert graph == {"mdann.errors": {"mdann.reproduce"}, "mdann.reproduce": {"mdann.errors"}}
    assert upward_imports(graph) == ["mdann.errors (floor 0) imports mdann.reproduce (floor 9)"]
    assert first_cycle(graph) == ["mdann.errors", "mdann.reproduce", "mdann.errors"]
