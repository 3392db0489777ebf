"""Sizes as a test (issue 12 item 9; ../shared/style.md): no function over 80 lines, no file over 500.

Every ``*.py`` of the package's source folders (pyproject's ``package-dir``)
is read with :mod:`ast`; a function's length is ``end_lineno − lineno + 1``
of its ``def`` (decorators excluded, docstring included), nested functions
and methods counted on their own.  What is not split yet is listed below,
each entry with the measured size and why it is still there; an entry that
is no longer over the limit fails too, so the list only shrinks.
"""
from __future__ import annotations

import ast
import pathlib
import tomllib

ROOT = pathlib.Path(__file__).resolve().parents[1]
MAX_FUNCTION_LINES = 80
MAX_FILE_LINES = 500

#: functions still over the limit, (file, function name) → why (measured 2026-12-15)
ALLOWED_FUNCTIONS: dict = {}

#: files still over the limit, file → why
ALLOWED_FILES: dict = {}


def package_files(root: pathlib.Path = ROOT) -> list[pathlib.Path]:
    """Every ``*.py`` directly in the package's source folders."""
    with open(root / "pyproject.toml", "rb") as fh:
        folders = tomllib.load(fh)["tool"]["setuptools"]["package-dir"].values()
    return sorted(f for folder in set(folders) for f in (root / folder).glob("*.py"))


def oversized(source: str) -> tuple[int, list[tuple[str, int]]]:
    """Number of lines of ``source`` and its functions over :data:`MAX_FUNCTION_LINES` as (name, lines)."""
    long = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            n = node.end_lineno - node.lineno + 1
            if n > MAX_FUNCTION_LINES:
                long.append((node.name, n))
    return len(source.splitlines()), long


def measure(root: pathlib.Path = ROOT) -> tuple[dict, dict]:
    """Files over the limit (relative path → lines) and functions over it ((path, name) → lines)."""
    files, functions = {}, {}
    for f in package_files(root):
        rel = f.relative_to(root).as_posix()
        n, long = oversized(f.read_text(encoding="utf-8"))
        if n > MAX_FILE_LINES:
            files[rel] = n
        for name, k in long:
            functions[(rel, name)] = max(k, functions.get((rel, name), 0))
    return files, functions


def test_the_measure_finds_a_planted_long_function_and_counts_lines():
    body = "".join(f"    x{i} = {i}\n" for i in range(79))
    n, long = oversized(f"def ok():\n{body}\ndef bad():\n{body}    y = 1\n")
    assert long == [("bad", 81)] and n == 2 * 80 + 2                   # 80 lines pass, 81 fail
    n, long = oversized("class K:\n    def m(self):\n" + "".join(f"        a = {i}\n" for i in range(85)))
    assert long == [("m", 86)]


def test_no_function_over_80_lines_and_no_file_over_500():
    files, functions = measure()
    assert len(package_files()) > 100                                   # the whole package was read
    new_functions = {k: v for k, v in functions.items() if k not in ALLOWED_FUNCTIONS}
    new_files = {k: v for k, v in files.items() if k not in ALLOWED_FILES}
    assert new_functions == {}, "split these by responsibility (style.md: functions under ~80 lines)"
    assert new_files == {}, "split these modules (style.md: files under ~500 lines)"


def test_the_allow_lists_hold_only_what_is_still_too_long():
    files, functions = measure()
    stale = sorted(set(ALLOWED_FUNCTIONS) - set(functions)) + sorted(set(ALLOWED_FILES) - set(files))
    assert stale == [], "no longer over the limit: remove these from the allow-lists of tests/test_sizes.py"
