"""The install's shape: one top-level name in site-packages, the layers' import rules
(``trimouse.estimator`` <- ``trimouse.devices`` <- ``trimouse.calibration`` <- the
application; no arrow upwards), and no import cycle inside a package."""

from __future__ import annotations

import ast
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LIBRARY = ("estimator", "devices", "calibration")  # source folders of trimouse.<name>
# what each library package may import of ours, besides itself
ALLOWED = {
    "estimator": set(),
    "devices": {"estimator"},
    "calibration": {"estimator", "devices"},
}


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every import of ``trimouse`` or of a bare library name."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        for name in names:
            top = name.split(".")[0]
            if top == "trimouse" or top in LIBRARY:
                found.append((node.lineno, name))
    return found


@pytest.mark.parametrize("package", LIBRARY)
def test_library_packages_import_only_the_layers_below_them(package: str) -> None:
    bad = []
    for path in sorted((REPO / package).rglob("*.py")):
        for line, name in _imports(path):
            parts = name.split(".")
            where = f"{path.relative_to(REPO)}:{line}: {name}"
            if parts[0] in LIBRARY:
                bad.append(f"{where} (a bare top-level name: import trimouse.{name})")
            elif len(parts) < 2 or parts[1] not in LIBRARY:
                bad.append(f"{where} (the application)")
            elif parts[1] != package and parts[1] not in ALLOWED[package]:
                bad.append(f"{where} (a layer above {package})")
    assert not bad, "\n".join(bad)


def test_the_application_imports_the_library_by_its_installed_names() -> None:
    bare = [
        f"{path.relative_to(REPO)}:{line}: {name}"
        for folder in ("trimouse", "tests", "benchmarks")
        for path in sorted((REPO / folder).rglob("*.py"))
        for line, name in _imports(path)
        if name.split(".")[0] in LIBRARY
    ]
    assert not bare, "\n".join(bare)


PACKAGES = (*LIBRARY, "trimouse")  # source folders; ``trimouse`` is the application
def _installed_name(package: str) -> str:
    return "trimouse" if package == "trimouse" else f"trimouse.{package}"


def _modules(root: Path, prefix: str) -> dict[str, Path]:
    """Every module below the folder ``root``, installed as ``prefix``: dotted name -> file."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join([prefix, *parts])] = path
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _runtime_imports(tree: ast.AST) -> list[ast.Import | ast.ImportFrom]:
    """Every import statement, inside functions too, but none under ``if TYPE_CHECKING:``
    (its ``else`` branch runs, and counts)."""
    found = []
    stack: list[ast.AST] = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            stack.extend(node.orelse)
            continue
        if isinstance(node, ast.Import | ast.ImportFrom):
            found.append(node)
        stack.extend(ast.iter_child_nodes(node))
    return found


def _import_graph(modules: dict[str, Path]) -> dict[str, dict[str, int]]:
    """module -> {module of the same package it imports at run time: the import's line}.

    ``from a.b import c`` is an edge to the module ``a.b.c`` when there is one, else to
    ``a.b``; a name below a module (``a.b.f``) is an edge to that module. A package's
    own ``__init__`` run on importing one of its modules is not counted: it is Python's
    order of loading, not a dependency of the importer.
    """
    graph: dict[str, dict[str, int]] = {}
    for name, path in modules.items():
        here = name if path.name == "__init__.py" else name.rpartition(".")[0]
        edges: dict[str, int] = {}
        for node in _runtime_imports(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = node.module or ""
                if node.level:  # relative: from the package ``level - 1`` above this one
                    anchor = here.split(".")[: len(here.split(".")) - node.level + 1]
                    base = ".".join([*anchor, base] if base else anchor)
                targets = [f"{base}.{a.name}" for a in node.names]
                targets = [t for t in targets if t in modules] or [base]
            for target in targets:
                while target and target not in modules:
                    target = target.rpartition(".")[0]
                if target and target != name:
                    edges.setdefault(target, node.lineno)
        graph[name] = edges
    return graph


def _strongly_connected(graph: dict[str, dict[str, int]]) -> list[set[str]]:
    """The components of more than one module (Tarjan's algorithm, iteratively)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: list[str] = []
    out = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        on_stack.append(root)
        while work:
            v, children = work[-1]
            for w in children:
                if w not in index:
                    index[w] = low[w] = len(index)
                    on_stack.append(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    component = set()
                    while True:
                        w = on_stack.pop()
                        component.add(w)
                        if w == v:
                            break
                    if len(component) > 1:
                        out.append(component)
    return out


def _one_cycle(graph: dict[str, dict[str, int]], component: set[str]) -> list[str]:
    """A shortest cycle through the component's first module, as its modules in order."""
    start = min(component)
    paths = {start: [start]}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v]):
                if w == start:
                    return [*paths[v], start]
                if w in component and w not in paths:
                    paths[w] = [*paths[v], w]
                    nxt.append(w)
        frontier = nxt
    raise AssertionError(f"no cycle through {start}")  # a component always has one


def _describe(graph: dict[str, dict[str, int]], cycle: list[str], modules: dict, root: Path) -> str:
    steps = [
        f"{modules[a].relative_to(root)}:{graph[a][b]} imports {b}"
        for a, b in zip(cycle, cycle[1:], strict=False)
    ]
    return " -> ".join(cycle) + "\n    " + "\n    ".join(steps)


def _report(
    graph: dict[str, dict[str, int]], component: set[str], modules: dict, root: Path
) -> str:
    """A component's modules, and one cycle through them with the import lines."""
    cycle = _one_cycle(graph, component)
    return f"{', '.join(sorted(component))}:\n  " + _describe(graph, cycle, modules, root)


@pytest.mark.parametrize("package", PACKAGES)
def test_no_import_cycle_inside_a_package(package: str) -> None:
    modules = _modules(REPO / package, _installed_name(package))
    graph = _import_graph(modules)
    found = [_report(graph, c, modules, REPO) for c in _strongly_connected(graph)]
    assert not found, "import cycles:\n" + "\n".join(found)


def test_the_cycle_check_sees_lazy_imports_and_skips_type_checking(tmp_path: Path) -> None:
    # a package whose two modules import each other, one lazily inside a function, and a
    # third imported back only for type checking
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from trimouse.pkg.b import f\nimport trimouse.pkg.c\n")
    (pkg / "b.py").write_text("def f():\n    from trimouse.pkg import a\n    return a\n")
    (pkg / "c.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from trimouse.pkg.a import x\n"
    )
    modules = _modules(pkg, "trimouse.pkg")
    graph = _import_graph(modules)
    components = _strongly_connected(graph)
    cycle = _one_cycle(graph, components[0])
    text = _describe(graph, cycle, modules, tmp_path)
    assert components == [{"trimouse.pkg.a", "trimouse.pkg.b"}]
    assert cycle == ["trimouse.pkg.a", "trimouse.pkg.b", "trimouse.pkg.a"]
    assert "pkg/b.py:2 imports trimouse.pkg.a" in text


@pytest.fixture(scope="module")
def installed_wheel(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(the wheel pip builds from this checkout, a folder it is installed into, no deps)."""
    out = tmp_path_factory.mktemp("wheel")
    source = out / "source"  # a copy: pip builds in the tree it is given (build/, egg-info)
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, source / name)
    for folder in ("estimator", "devices", "calibration", "trimouse"):
        shutil.copytree(REPO / folder, source / folder,
                        ignore=shutil.ignore_patterns("__pycache__"))
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", str(out),
         str(source)],
        check=True,
        capture_output=True,
    )
    (wheel,) = out.glob("trimouse-*.whl")
    site = out / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", str(site),
         str(wheel)],
        check=True,
        capture_output=True,
    )
    return wheel, site


def _installed_env(site: Path) -> dict[str, str]:
    """The test environment's dependencies, but trimouse from ``site`` alone."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(site)
    return env


def test_the_wheel_installs_one_top_level_name(installed_wheel: tuple[Path, Path]) -> None:
    wheel, site = installed_wheel
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names}
    assert {t for t in top if not t.endswith(".dist-info")} == {"trimouse"}
    for expected in (
        "trimouse/estimator/ekf/filter.py",
        "trimouse/estimator/thesis/odometry.py",
        "trimouse/devices/udev/70-trimouse.rules",
        "trimouse/devices/foxglove/trimouse-layout.json",
        "trimouse/calibration/lsq/solve.py",
        "trimouse/estimator/py.typed",
        "trimouse/msg/MouseCounts.msg",
        "trimouse/cli.py",
    ):
        assert expected in names
    # installed from the wheel (not the checkout), the package imports from anywhere
    probe = subprocess.run(
        [sys.executable, "-c",
         "import trimouse.estimator.params as m, trimouse.cli; print(m.__file__)"],
        cwd=site.parent,
        env=_installed_env(site),
        capture_output=True,
        text=True,
        check=True,
    )
    assert Path(probe.stdout.strip()).is_relative_to(site)


# the ecosystem's readers (rosbags, mcap with the schemas, evo) on a non-editable install
ECOSYSTEM_TESTS = ("trimouse/test_export.py", "devices/test_foxglove.py", "trimouse/test_evo.py")


def test_the_ecosystem_tests_pass_on_the_installed_wheel(
    installed_wheel: tuple[Path, Path], tmp_path: Path
) -> None:
    _, site = installed_wheel
    tests = tmp_path / "tests"
    tests.mkdir()
    for name in ("conftest.py", *ECOSYSTEM_TESTS):  # in the repository's layout
        (tests / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(REPO / "tests" / name, tests / name)
    shutil.copy(REPO / "README.md", tmp_path / "README.md")  # test_evo reads its commands
    run = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests",
         "-W", "ignore::DeprecationWarning"],
        cwd=tmp_path,
        env=_installed_env(site),
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-2000:]
    assert re.search(r"(\d+) passed", run.stdout), run.stdout[-2000:]
    assert "skipped" not in run.stdout, run.stdout[-2000:]
