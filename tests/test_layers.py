"""The package's import graph keeps the layers of docs/architecture.md, the typing keeps its
``Any`` budget, and the refactors that keep them change no measured point.

The graph is read with :mod:`ast` from the source tree (``labrig/``, ``instruments/`` as
``labrig.instruments``, ``protocols/`` as ``labrig.protocols``): every ``import`` and
``from ... import`` statement, at module level, inside functions and under
``if TYPE_CHECKING:`` alike (a type is a dependency too). The layers and which modules belong to
each are read from the table "The layers" of docs/architecture.md, so the doc and the test
cannot disagree. Plugin loading by name (``importlib.import_module``: the protocol and
instrument registries) is not an import statement and is not in the graph.
"""

from __future__ import annotations

import ast
import hashlib
import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCE_ROOTS = {"labrig": ROOT / "labrig", "labrig.instruments": ROOT / "instruments",
                "labrig.protocols": ROOT / "protocols"}
ARCHITECTURE = ROOT / "docs" / "architecture.md"

#: the most uses of ``typing.Any`` (:func:`count_any`) the package may have; lower it when a
#: change removes some (445 by this count on main at 8676a90; 118 after the typed bench sections,
#: JSON and snapshot types of issue 19; the fit package holds 43 of them)
ANY_BUDGET = 114


def modules() -> dict[str, Path]:
    """Dotted module name -> source file, for every module of the installed package."""
    out: dict[str, Path] = {}
    for package, directory in SOURCE_ROOTS.items():
        for path in sorted(directory.rglob("*.py")):
            parts = list(path.relative_to(directory).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([package, *parts])] = path
    return out


def _owner(name: str, known: dict[str, Path]) -> str | None:
    """The module of ``known`` that ``name`` (a module or a name in one) belongs to."""
    while name and name not in known:
        name = name.rpartition(".")[0]
    return name or None


def import_graph() -> dict[str, set[str]]:
    """Module -> the labrig modules it imports (explicitly; a parent package that Python runs
    on the way is not an edge: package faces only hand names on)."""
    known = modules()
    graph: dict[str, set[str]] = {}
    for module, path in known.items():
        package = module if path.name == "__init__.py" else module.rpartition(".")[0]
        deps: set[str | None] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.Import):
                deps |= {_owner(a.name, known) for a in node.names if a.name.startswith("labrig")}
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package
                    for _ in range(node.level - 1):
                        up = up.rpartition(".")[0]
                    base = f"{up}.{base}" if base else up
                if base.split(".")[0] != "labrig":
                    continue
                for alias in node.names:   # from labrig import store: the module labrig.store
                    full = f"{base}.{alias.name}"
                    deps.add(full if full in known else _owner(base, known))
        graph[module] = {d for d in deps if d is not None and d != module}
    return graph


def documented_layers() -> list[tuple[str, list[str]]]:
    """``(layer, module prefixes)`` from the table of docs/architecture.md, top layer first."""
    text = ARCHITECTURE.read_text(encoding="utf-8")
    section = text.split("## The layers", 1)[1].split("\n## ", 1)[0]
    rows = []
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 2 or not line.lstrip().startswith("|") or set(cells[0]) <= {"-", " "}:
            continue
        names = re.findall(r"`(labrig[\w.]*)`", cells[1])
        if names:
            rows.append((cells[0], names))
    return rows


def layer_of() -> dict[str, tuple[int, str]]:
    """Module prefix -> (rank, layer name); rank 0 is the bottom layer."""
    rows = documented_layers()
    return {prefix: (len(rows) - 1 - i, layer)
            for i, (layer, prefixes) in enumerate(rows) for prefix in prefixes}


def rank(module: str, prefixes: dict[str, tuple[int, str]]) -> tuple[int, str] | None:
    """The layer of ``module``: that of its longest documented prefix."""
    name = module
    while name:
        if name in prefixes:
            return prefixes[name]
        name = name.rpartition(".")[0]
    return None


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_graph_reader_sees_function_level_and_relative_imports():
    graph = import_graph()
    # labrig/bench/resume.py imports the run engine at module level; labrig/api.py imports the
    # fit inside a function; labrig/protocols/__init__.py names its modules absolutely
    assert "labrig.runner.engine" in graph["labrig.bench.resume"]
    assert "labrig.fit" in graph["labrig.api"]
    assert "labrig.protocols.preload" in graph["labrig.protocols"]
    # a known circle, made by hand, is found
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_import_cycle():
    assert cycles(import_graph()) == []


def test_every_module_has_a_documented_layer():
    prefixes = layer_of()
    assert [layer for layer, _ in documented_layers()][0] == "face"
    missing = sorted(m for m in modules() if rank(m, prefixes) is None)
    assert missing == [], f"modules in no layer of docs/architecture.md: {missing}"


def test_no_import_goes_up_a_layer():
    prefixes = layer_of()
    upward = []
    for module, deps in import_graph().items():
        here = rank(module, prefixes)
        for dep in sorted(deps):
            there = rank(dep, prefixes)
            if here is not None and there is not None and there[0] > here[0]:
                upward.append(f"{module} ({here[1]}) imports {dep} ({there[1]})")
    assert upward == []


def test_the_run_package_is_a_plain_function_and_the_version_its_own_module():
    import labrig
    import labrig.runner.engine  # noqa: F401 - the engine's package loaded
    from labrig import api
    from labrig.version import __version__

    assert labrig.run is api.run and callable(labrig.run)
    assert labrig.__version__ == __version__
    from labrig.store import provenance

    assert provenance.LABRIG_VERSION == __version__


def _annotations(tree: ast.AST) -> list[ast.expr]:
    out: list[ast.expr] = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            args = node.args
            out += [a.annotation for a in (*args.posonlyargs, *args.args, *args.kwonlyargs,
                                          *filter(None, (args.vararg, args.kwarg)))
                    if a.annotation is not None]
            out += [node.returns] if node.returns is not None else []
        elif isinstance(node, ast.AnnAssign):
            out.append(node.annotation)
    return out


def _any_names(tree: ast.AST) -> int:
    return sum(1 for node in ast.walk(tree)
               if isinstance(node, ast.Name) and node.id == "Any"
               or isinstance(node, ast.Attribute) and node.attr == "Any")


def count_any(paths: list[Path]) -> int:
    """Uses of ``Any`` (``Any`` and ``typing.Any`` nodes, and those inside quoted annotations;
    imports not counted) in ``paths``."""
    n = 0
    for path in paths:
        tree = ast.parse(path.read_text(encoding="utf-8"))
        n += _any_names(tree)
        for annotation in _annotations(tree):
            if isinstance(annotation, ast.Constant) and isinstance(annotation.value, str):
                n += _any_names(ast.parse(annotation.value, mode="eval"))
    return n


def test_count_any_counts_names_attributes_and_quoted_annotations(tmp_path):
    src = tmp_path / "m.py"
    src.write_text("import typing\nfrom typing import Any\n"
                   "def f(a: Any, b: typing.Any, c: 'dict[str, Any]') -> 'Any':\n"
                   "    return 'Any object'\n")
    assert count_any([src]) == 4   # not the import, not the prose string


def test_any_stays_within_its_budget():
    n = count_any(list(modules().values()))
    assert n <= ANY_BUDGET, (f"{n} uses of Any in labrig/, instruments/, protocols/ (budget "
                             f"{ANY_BUDGET}): type the new code with precise types, object, a "
                             f"TypedDict or a Protocol")


#: sha256 of the points and traces of the campaign of :func:`simulated_points_sha256`, computed
#: by that function's code from main's commit 8676a90 (before the engine and bench moved:
#: ``git archive 8676a90`` into a temp dir, ``pip install --no-deps --target`` there, run with
#: that directory first on PYTHONPATH, outside the worktree, with ``labrig.runner.engine`` for the
#: engine's module path)
REFERENCE_POINTS_SHA256 = "f7795b15f7cb4bedbf2a53648fc4814ae533bed98583b760ed1ada470ac16933"


def simulated_points_sha256(path: Path) -> str:
    """Run every registered protocol with its defaults on the simulated bench (seed 11) into the
    archive ``path``; the sha256 over each run's protocol name, each point column but the wall
    clock's ``timestamp_s`` (name, dtype, bytes) and each trace (time base, channel, bytes)."""
    from labrig import store
    from labrig.bench import connect
    from labrig.protocols import PROTOCOLS, get
    from labrig.runner.engine import RunEngine

    bench = connect(seed=11)
    try:
        with store.open(path, "a") as archive:
            engine = RunEngine(bench, archive, progress=False)
            for name in PROTOCOLS:
                result = engine.run(get(name).from_values({}))
                assert result.status == "complete", result.error
    finally:
        bench.close()
    digest = hashlib.sha256()
    with store.open(path, "r") as archive:
        for run in archive.runs:
            points = run.points
            digest.update(run.protocol.encode())
            for column in points.columns:
                if column == "timestamp_s":
                    continue
                values = np.ascontiguousarray(points[column].to_numpy())
                digest.update(column.encode())
                digest.update(str(values.dtype).encode())
                digest.update(values.tobytes())
            for i in range(len(points)):
                if points["trace_index"].iloc[i] < 0:
                    continue
                trace = run.trace(i)
                digest.update(np.ascontiguousarray(trace.t_s).tobytes())
                for channel in sorted(trace.data):
                    digest.update(channel.encode())
                    digest.update(np.ascontiguousarray(trace.data[channel]).tobytes())
    return digest.hexdigest()


@pytest.mark.timeout(600)
def test_the_simulated_campaign_measures_the_same_points_as_before_the_refactor(tmp_path):
    assert simulated_points_sha256(tmp_path / "campaign.h5") == REFERENCE_POINTS_SHA256


if __name__ == "__main__":   # `make test` prints the count
    print(f"Any: {count_any(list(modules().values()))} uses in labrig/, instruments/, "
          f"protocols/ (budget {ANY_BUDGET}, tests/test_layers.py)")
