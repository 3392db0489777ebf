"""The layers of ../shared/design.md, as a test (issue 12).

components → topologies → solvers → core, with fmus beside the solvers:

* ``components`` (blocks, the error family, discretization) imports no other layer;
* ``topologies`` may import ``components``;
* ``solvers`` may import ``components`` and ``topologies``;
* ``fmus`` may import ``components`` and ``topologies`` (not the solvers);
* ``core`` — the public face ``meshflight``, the CLI and the reports — may
  import everything, and nothing imports it.

The package's imports are read with :mod:`ast` from the source folders, every
``import`` and ``from … import`` anywhere in a module (function-level imports
included, since they run too) plus ``importlib.import_module("<literal>")``.
The test fails on any edge against the direction and on any import cycle
between modules, and is itself checked to fail on a planted upward import.
"""
from __future__ import annotations

import ast
import pathlib
import subprocess
import sys
import textwrap
import tomllib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = "meshflight"

#: which layers each layer may import (its own included)
ALLOWED = {
    "components": {"components"},
    "topologies": {"components", "topologies"},
    "solvers": {"components", "topologies", "solvers"},
    "fmus": {"components", "topologies", "fmus"},
    "core": {"components", "topologies", "solvers", "fmus", "core"},
}


#: cycles still to be broken (issue 12), tolerated only within these module sets (none left: the
#: mjls <-> hinf cycle went when the SMS verdict moved to solvers/_sms.py).  Any cycle fails.
KNOWN_CYCLES: list[set] = []


# -- the checker -----------------------------------------------------------------------------------
def package_dirs(root: pathlib.Path) -> dict[str, pathlib.Path]:
    """Package name → source folder, from pyproject's ``[tool.setuptools] package-dir``."""
    with open(root / "pyproject.toml", "rb") as fh:
        mapping = tomllib.load(fh)["tool"]["setuptools"]["package-dir"]
    return {pkg: root / folder for pkg, folder in mapping.items()}


def find_modules(dirs: dict[str, pathlib.Path]) -> dict[str, pathlib.Path]:
    """Module name → file for every ``*.py`` directly in each package folder."""
    out = {}
    for pkg, folder in dirs.items():
        for f in sorted(folder.glob("*.py")):
            out[pkg if f.name == "__init__.py" else f"{pkg}.{f.stem}"] = f
    return out


def layer(module: str) -> str:
    """The layer a module of the package belongs to (``core`` for ``meshflight`` and its own modules)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in ALLOWED and parts[1] != "core" else "core"


def _known(name: str, modules) -> str | None:
    """The longest prefix of a dotted name that is a module of the package."""
    parts = name.split(".")
    for k in range(len(parts), 0, -1):
        cand = ".".join(parts[:k])
        if cand in modules:
            return cand
    return None


def imports_of(module: str, source: str, modules, is_package: bool = False) -> list[tuple[str, int]]:
    """(imported module, line) for every import of a package module in ``source``."""
    base = module.split(".") if is_package else module.split(".")[:-1]
    out = []

    def add(name: str | None, line: int):
        target = _known(name, modules) if name and name.split(".")[0] == PACKAGE else None
        if target:
            out.append((target, line))

    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(alias.name, node.lineno)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                stem = base[:len(base) - (node.level - 1)]
                frm = ".".join(stem + ([node.module] if node.module else []))
            else:
                frm = node.module
            for alias in node.names:             # ``from pkg import submodule`` imports the submodule
                add(f"{frm}.{alias.name}" if f"{frm}.{alias.name}" in modules else frm, node.lineno)
        elif (isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str)
              and (getattr(node.func, "attr", None) or getattr(node.func, "id", None)) == "import_module"):
            add(node.args[0].value, node.lineno)
    return out


def import_graph(modules: dict[str, pathlib.Path]) -> dict[str, list[tuple[str, int]]]:
    """Module → [(imported module, line)] over the whole package."""
    return {m: imports_of(m, p.read_text(encoding="utf-8"), modules, p.name == "__init__.py")
            for m, p in modules.items()}


def violations(graph) -> list[str]:
    """Every edge against the layer direction, as ``module:line imports target (a → b)``."""
    bad = []
    for m, edges in sorted(graph.items()):
        for target, line in edges:
            if layer(target) not in ALLOWED[layer(m)]:
                bad.append(f"{m}:{line} imports {target} ({layer(m)} → {layer(target)})")
    return bad


def cycles(graph) -> list[list[str]]:
    """Every import cycle between modules: strongly connected components of two or more (Tarjan)."""
    succ = {m: sorted({t for t, _ in edges if t != m}) for m, edges in graph.items()}
    index, low, stack, on, found = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in succ.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(succ):
        if v not in index:
            visit(v)
    return sorted(found)


def tolerated(found: list[list[str]]) -> list[list[str]]:
    """The cycles not inside one of :data:`KNOWN_CYCLES`."""
    return [c for c in found if not any(set(c) <= known for known in KNOWN_CYCLES)]


def check(root: pathlib.Path) -> tuple[list[str], list[list[str]]]:
    """(layer violations, import cycles) of the package whose pyproject.toml is in ``root``."""
    graph = import_graph(find_modules(package_dirs(root)))
    return violations(graph), cycles(graph)


# -- the package -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def graph():
    return import_graph(find_modules(package_dirs(ROOT)))


def test_every_layer_folder_is_scanned(graph):
    # design.md's layout: one folder per layer, each mapped into the one namespace
    assert {layer(m) for m in graph} == set(ALLOWED)
    assert sum(len(e) for e in graph.values()) > 100         # the scan sees the imports at all


def test_no_import_runs_against_the_layers(graph):
    bad = violations(graph)
    assert not bad, "imports against components → topologies → solvers → core (fmus beside):\n" + "\n".join(bad)


def test_no_import_cycle_between_modules(graph):
    found = tolerated(cycles(graph))
    assert not found, "import cycles:\n" + "\n".join(" ↔ ".join(c) for c in found)


# -- the checker fails when it should --------------------------------------------------------------
def test_checker_flags_a_planted_upward_import_in_a_synthetic_graph():
    graph = {
        "meshflight.components.base": [("meshflight.components.errors", 3)],
        "meshflight.components.errors": [],
        "meshflight.solvers.cosim": [("meshflight.components.base", 5)],
        "meshflight.components.vehicles": [("meshflight.solvers.cosim", 40)],    # planted: upward
        "meshflight.fmus.codegen": [("meshflight.solvers.cosim", 9)],            # planted: fmus → solvers
        "meshflight.topologies.loader": [("meshflight.errors", 2)],              # planted: into the face
        "meshflight.errors": [("meshflight.components.errors", 1)],
    }
    bad = violations(graph)
    assert bad == ["meshflight.components.vehicles:40 imports meshflight.solvers.cosim (components → solvers)",
                   "meshflight.fmus.codegen:9 imports meshflight.solvers.cosim (fmus → solvers)",
                   "meshflight.topologies.loader:2 imports meshflight.errors (topologies → core)"]
    assert cycles(graph) == []
    graph["meshflight.components.base"].append(("meshflight.components.vehicles", 7))    # planted: a cycle
    assert cycles(graph) == [["meshflight.components.base", "meshflight.components.vehicles",
                              "meshflight.solvers.cosim"]]
    assert tolerated(cycles(graph)) == cycles(graph)


def test_checker_flags_a_planted_function_level_import_in_a_source_tree(tmp_path):
    """A copy of the layout with one upward import inside a function and one relative-import cycle."""
    (tmp_path / "pyproject.toml").write_text(textwrap.dedent("""\
        [tool.setuptools]
        package-dir = { "meshflight" = "core", "meshflight.components" = "components", "meshflight.solvers" = "solvers" }
        """))
    files = {
        "core/__init__.py": "import importlib\n",
        "core/errors.py": "from meshflight.components.errors import MeshflightError\n",
        "components/__init__.py": "from .base import Block\n",
        "components/errors.py": "class MeshflightError(Exception):\n    pass\n",
        "components/base.py": textwrap.dedent("""\
            from meshflight.components.errors import MeshflightError

            class Block:
                def step(self):
                    from meshflight.solvers import cosim   # planted: upward, inside a function
                    return cosim
            """),
        "solvers/__init__.py": "",
        "solvers/cosim.py": "from meshflight.components import Block\nfrom . import plant\n",
        "solvers/plant.py": "def f():\n    from .cosim import simulate\n",
    }
    for rel, text in files.items():
        (tmp_path / rel).parent.mkdir(exist_ok=True)
        (tmp_path / rel).write_text(text)
    bad, found = check(tmp_path)
    assert bad == ["meshflight.components.base:5 imports meshflight.solvers.cosim (components → solvers)"]
    assert any({"meshflight.solvers.cosim", "meshflight.solvers.plant"} <= set(c) for c in found)
    # without the planted import no edge runs upward, and the one cycle left is the planted relative one
    (tmp_path / "components/base.py").write_text("from meshflight.components.errors import MeshflightError\n")
    assert check(tmp_path) == ([], [["meshflight.solvers.cosim", "meshflight.solvers.plant"]])


def test_import_module_with_a_literal_counts_as_an_import():
    mods = {"meshflight", "meshflight.components", "meshflight.components.base", "meshflight.solvers",
            "meshflight.solvers.mjls"}
    src = "import importlib\n\ndef f():\n    return importlib.import_module('meshflight.solvers.mjls')\n"
    edges = imports_of("meshflight.components.base", src, mods)
    assert edges == [("meshflight.solvers.mjls", 4)]


# -- solvers never read files (issue 12, item 5) ---------------------------------------------------
#: modules that parse TOML; a solver reads the typed specs and the Diagram, never the text
TOML_MODULES = {"tomllib", "tomli", "toml"}
#: the loader's file readers, which a solver must not call on a diagram's topology
LOADER_NAMES = {"load", "read_toml", "parse_toml"}
#: accessors of the raw document the loader keeps for the topology layer (topologies.rebuild, .writer)
DOCUMENT_ACCESSORS = {"explicit", "patterned", "pattern", "block_overrides"}


def _names_a_topology(call: ast.Call) -> bool:
    """Whether a call's arguments or receiver mention a topology: ``x.source``, a ``*topolog*``/``*toml*``
    name, or a ``"….toml"`` literal."""
    for sub in ast.walk(call):
        if isinstance(sub, ast.Attribute) and sub.attr == "source":
            return True
        if isinstance(sub, ast.Name) and ("topolog" in sub.id.lower() or "toml" in sub.id.lower()):
            return True
        if isinstance(sub, ast.Constant) and isinstance(sub.value, str) and sub.value.lower().endswith(".toml"):
            return True
    return False


def topology_reads(source: str, *, files: bool = True) -> list[str]:
    """``line: what`` for each place ``source`` reads a topology file or the raw TOML document.

    With ``files``: an import of a TOML parser, an import of the loader's file readers, ``open()`` /
    ``read_text()`` / ``read_bytes()`` on something naming a topology.  Always: ``x.origin.explicit()``
    (and the other accessors of :class:`meshflight.topologies.specs.Origin`) and ``x["document"]``.
    """
    bad = []
    for node in ast.walk(ast.parse(source)):
        if files and isinstance(node, ast.Import):
            bad += [f"{node.lineno}: imports {a.name}" for a in node.names if a.name.split(".")[0] in TOML_MODULES]
        elif files and isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            if mod.split(".")[0] in TOML_MODULES:
                bad.append(f"{node.lineno}: imports from {mod}")
            elif "topologies" in mod or (node.level and mod in ("loader", "")):
                bad += [f"{node.lineno}: imports {a.name} from {mod}" for a in node.names if a.name in LOADER_NAMES]
        elif isinstance(node, ast.Call) and isinstance(node.func, (ast.Name, ast.Attribute)):
            f = node.func
            name = f.id if isinstance(f, ast.Name) else f.attr
            if files and name in ("open", "read_text", "read_bytes") and _names_a_topology(node):
                bad.append(f"{node.lineno}: {name}() on a topology")
            if (isinstance(f, ast.Attribute) and name in DOCUMENT_ACCESSORS and isinstance(f.value, ast.Attribute)
                    and f.value.attr == "origin"):
                bad.append(f"{node.lineno}: reads the raw document (.origin.{name}())")
        elif isinstance(node, ast.Subscript) and isinstance(node.slice, ast.Constant) and node.slice.value == "document":
            bad.append(f"{node.lineno}: reads the raw document ([\"document\"])")
    return sorted(bad, key=lambda b: int(b.split(":")[0]))        # ast.walk is breadth-first


def test_no_solver_reads_a_topology_file_and_no_solver_or_core_module_the_raw_document():
    dirs = package_dirs(ROOT)
    found = []
    for pkg, folder in dirs.items():
        lyr = layer(pkg)
        if lyr not in ("solvers", "core"):
            continue
        for f in sorted(folder.glob("*.py")):
            found += [f"{f.relative_to(ROOT)}:{b}" for b in topology_reads(f.read_text(), files=lyr == "solvers")]
    assert not found, "solvers/core reading a topology or the raw TOML document:\n" + "\n".join(found)


def test_topology_read_checker_flags_planted_reads():
    planted = textwrap.dedent("""\
        import tomllib
        from meshflight.topologies.loader import read_toml
        from ..topologies import load

        def again(diagram):
            with open(diagram.source, "rb") as fh:
                doc = tomllib.load(fh)
            text = pathlib.Path("topologies/thesis/ch2_predecessor.toml").read_text()
            tables = diagram.origin.explicit()
            return diagram.meta["document"]["blocks"], doc, text, tables
        """)
    assert topology_reads(planted) == [
        "1: imports tomllib", "2: imports read_toml from meshflight.topologies.loader", "3: imports load from topologies",
        "6: open() on a topology", "8: read_text() on a topology", "9: reads the raw document (.origin.explicit())",
        "10: reads the raw document ([\"document\"])"]
    assert topology_reads(planted, files=False) == ["9: reads the raw document (.origin.explicit())",
                                                     "10: reads the raw document ([\"document\"])"]
    # a log file is not a topology, and the typed specs are what a solver reads
    clean = "def f(path, d):\n    with open(path + '.partial', 'wb') as fh:\n        return d.analysis.inputs, fh\n"
    assert topology_reads(clean) == []


# -- what the layering buys ------------------------------------------------------------------------
def _loaded_after(statement: str) -> list[str]:
    code = f"import sys\n{statement}\nprint('\\n'.join(sorted(m for m in sys.modules if m.startswith('meshflight'))))"
    # -P and a neutral working directory: the package as installed, not the bare folders of the checkout
    out = subprocess.run([sys.executable, "-P", "-c", code], check=True, capture_output=True, text=True,
                         cwd=str(ROOT.parent))
    return out.stdout.split()


def test_importing_the_components_loads_no_solver_and_no_other_layer():
    loaded = _loaded_after("import meshflight.components")
    assert "meshflight.components" in loaded
    assert [m for m in loaded if layer(m) not in ("components", "core")] == []
    assert [m for m in loaded if layer(m) == "core"] == ["meshflight"]     # the face, lazily


def test_importing_the_topologies_loads_no_solver():
    loaded = _loaded_after("import meshflight.topologies")
    assert "meshflight.topologies.loader" in loaded
    assert not [m for m in loaded if m.startswith(("meshflight.solvers", "meshflight.fmus"))]


def test_the_face_still_offers_its_names():
    loaded = _loaded_after("import meshflight as mf; assert mf.load and mf.simulate and mf.MJLS "
                           "and mf.errors.MeshflightError is mf.MeshflightError")
    assert {"meshflight.solvers.cosim", "meshflight.solvers.mjls", "meshflight.fmus"} <= set(loaded)
