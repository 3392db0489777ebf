"""Every public name has a numpydoc docstring that documents every public argument (issue 12, item 10).

As python-control tests its own (control/tests/docstrings_test.py): the names
are those of ``meshflight.__all__``, of each subpackage's ``__all__`` (for
:mod:`meshflight.solvers`, its lazy table) and of the ``__all__`` of the
solver modules that declare one.  A function's arguments — a class's
constructor arguments — must each appear in a ``Parameters`` section (for a
dataclass, ``Attributes`` also counts), written ``name : type`` or
``name1, name2 : type``; ``self``, private (``_x``) and ``*args``/``**kwargs``
arguments are exempt.
"""
from __future__ import annotations

import dataclasses
import importlib
import inspect
import re

import pytest

import meshflight

SECTION = re.compile(r"^(\s*)(Parameters|Attributes|Other Parameters)\s*\n\1-{3,}\s*$", re.M)
#: modules whose __all__ is checked besides the packages' (modules that declare one)
MODULES = ["meshflight.solvers.stability", "meshflight.solvers.synthesis", "meshflight.solvers.executors",
           "meshflight.topologies.rebuild", "meshflight.topologies.specs", "meshflight.topologies.writer"]


def documented(doc: str) -> set[str]:
    """Names documented in the Parameters / Attributes / Other Parameters sections of a numpydoc docstring."""
    doc = inspect.cleandoc(doc or "")
    names: set[str] = set()
    for m in SECTION.finditer(doc):
        indent = len(m.group(1))
        lines = doc[m.end():].splitlines()[1:]
        for k, line in enumerate(lines):
            if not line.strip():
                continue
            lead = len(line) - len(line.lstrip())
            if lead < indent:
                break
            if lead > indent:
                continue                         # the description of the entry above
            if k + 1 < len(lines) and re.match(r"^\s*-{3,}\s*$", lines[k + 1]):
                break                            # the title of the next section
            head = line.strip().split(" : ")[0]
            names |= {n.strip().lstrip("*") for n in head.split(",")}
    return names


def public_names():
    seen = {}
    sources = [(meshflight, list(meshflight.__all__))]
    for sub in ("components", "topologies"):
        mod = importlib.import_module(f"meshflight.{sub}")
        sources.append((mod, list(getattr(mod, "__all__", []))))
    solvers = importlib.import_module("meshflight.solvers")
    sources.append((solvers, sorted(getattr(solvers, "__all__", None) or solvers._LAZY)))
    for name in MODULES:
        mod = importlib.import_module(name)
        sources.append((mod, list(mod.__all__)))
    for mod, names in sources:
        for n in names:
            obj = getattr(mod, n)
            if inspect.ismodule(obj) or not (inspect.isfunction(obj) or inspect.isclass(obj)):
                continue
            seen.setdefault(f"{obj.__module__}.{obj.__qualname__}", obj)
    return sorted(seen.items())


def missing_arguments(obj) -> list[str]:
    """Public arguments of ``obj`` (a function, or a class's constructor) that its docstring does not document.

    A block type (a :class:`~meshflight.components.Block` subclass) is built as
    ``Type(name, **params)``: its arguments are its declared ``parameters``,
    each of which must carry a ``doc`` (the topology reference is made of them).
    """
    from meshflight.components import Block
    if inspect.isclass(obj) and issubclass(obj, Block) and obj is not Block:
        return [p.name for p in obj.parameters if not (p.doc or "").strip()]
    if inspect.isclass(obj):
        init = obj.__dict__.get("__init__") or next((c.__dict__["__init__"] for c in obj.__mro__[1:-1]
                                                     if "__init__" in c.__dict__), None)
        if init is None:
            return []
        func, docs = init, documented(obj.__doc__) | documented(init.__doc__)
    else:
        func, docs = obj, documented(obj.__doc__)
    try:
        sig = inspect.signature(func)
    except (TypeError, ValueError):
        return []
    args = [p.name for p in sig.parameters.values()
            if p.name not in ("self", "cls") and not p.name.startswith("_")
            and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
    return [a for a in args if a not in docs]


NAMES = public_names()


def test_the_public_names_are_found():
    """The walk finds the documented entry points (a test that cannot find them cannot fail)."""
    names = {k.rsplit(".", 1)[-1] for k, _ in NAMES}
    assert {"load", "simulate", "linearize", "MJLS", "hinf_norm", "Block", "LagVehicle", "rebuild", "run",
            "map_jobs", "hinf_synthesis", "propagation"} <= names
    assert len(NAMES) > 60


@pytest.mark.parametrize("qualname, obj", NAMES, ids=[k for k, _ in NAMES])
def test_public_name_has_a_numpydoc_docstring(qualname, obj):
    doc = inspect.getdoc(obj) if not inspect.isclass(obj) else obj.__doc__
    assert doc and doc.strip(), f"{qualname} has no docstring"
    missing = missing_arguments(obj)
    assert not missing, f"{qualname}: arguments not documented in 'Parameters': {', '.join(missing)}"


def test_the_parser_reads_numpydoc():
    doc = """Summary.

    Parameters
    ----------
    a, b : float
        Two numbers.
    c : int, optional
        Described on
        two lines.
    **kw
        Passed on.

    Returns
    -------
    x : float
    """
    assert documented(doc) == {"a", "b", "c", "kw"}

    def f(a, b, c, d=1, *args, _private=2, **kw):
        pass
    f.__doc__ = doc
    assert missing_arguments(f) == ["d"]

    @dataclasses.dataclass
    class K:
        """K.

        Attributes
        ----------
        x : float
        """
        x: float
        y: float = 0.0
    assert missing_arguments(K) == ["y"]


def test_components_all_lists_every_registered_block():
    """issue 12: components/__init__ omitted the UAV and MIMO blocks."""
    import meshflight.components as c
    assert sorted(n for n in c.REGISTRY if n not in c.__all__) == []
    assert all(hasattr(c, n) for n in c.__all__)
