"""Property-based fuzzing of ``meshflight check`` with hypothesis (issue 18, deliverable 5).

The same contract as ``test_fuzz_topologies.py`` (whose writer, vocabulary and tree helpers this file
reuses), driven by hypothesis strategies instead of ``random.Random``:

* a shipped topology (``st.sampled_from``) with a list of structural / value mutations applied to its
  parsed tree (set a value, delete, nest deeply, add a key, duplicate a list item, scale a number, turn
  it into a boolean ...), written back with the harness's TOML writer;
* a shipped topology's text with a list of text damages (cut, drop, duplicate, junk, moved line, deep
  nesting);
* random TOML documents over the topology vocabulary (``st.recursive`` values, optionally a
  ``blocks`` array of plausible blocks), and raw token soup.

Property, through the CLI's ``main`` in-process: exit 0 with nothing on stderr, or exit 2 with exactly
one ``meshflight: error:`` line — never an internal error or a traceback, never more than
``CASE_SECONDS`` (a SIGALRM watchdog turns a hang into a failure instead of a stuck suite), and no file
left beside the topology (each case runs in a fresh working directory).

Settings: ``derandomize=True`` and ``database=None``, so every run draws the same examples and nothing
writes a ``.hypothesis`` folder (its caches go to a temporary directory, see below).  ``FAST`` = 400
examples per test in ``make test`` (the file takes about 22 s on 2 cores); ``pytest --runslow`` adds
``SLOW`` = 4 000 examples per test (about 3.5 min).  A failure prints the shrunk falsifying example.
"""
from __future__ import annotations

import atexit
import contextlib
import copy
import io
import json
import math
import os
import shutil
import signal
import sys
import tempfile
import time
import tomllib

import pytest

import hypothesis.configuration
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

sys.path.insert(0, os.path.dirname(__file__))
from test_fuzz_topologies import (  # noqa: E402
    CASE_SECONDS, EXTREME, KEYS, ROOT, SHIPPED, TYPES, WRONG, _get, _nest, _paths, _set, dumps,
)

from meshflight.cli import main  # noqa: E402

FAST, SLOW = 400, 4000

# database=None keeps the example database off, but hypothesis still caches unicode tables and source
# constants under ./.hypothesis: send those to a temporary directory removed at exit, so a test run
# leaves nothing in the tree (an explicit HYPOTHESIS_STORAGE_DIRECTORY is respected)
if not os.environ.get("HYPOTHESIS_STORAGE_DIRECTORY"):
    _STORAGE = tempfile.mkdtemp(prefix="meshflight-hypothesis-")
    atexit.register(shutil.rmtree, _STORAGE, ignore_errors=True)
    hypothesis.configuration.set_hypothesis_home_dir(_STORAGE)

TEXTS = {p: open(p, encoding="utf-8").read() for p in SHIPPED}
PARSED = {p: tomllib.loads(t) for p, t in TEXTS.items()}


def _settings(n: int):
    return settings(max_examples=n, deadline=None, derandomize=True, database=None, print_blob=False,
                    suppress_health_check=list(HealthCheck))


# -- the contract ---------------------------------------------------------------------------------------
class _Hang(BaseException):
    """Raised by the watchdog; a BaseException so the CLI's ``except Exception`` cannot swallow it."""


def _alarm(signum, frame):
    raise _Hang()


@contextlib.contextmanager
def _capture_stderr():
    buf, old = io.StringIO(), sys.stderr
    sys.stderr = buf
    try:
        yield buf
    finally:
        sys.stderr = old


def check_contract(text: str, label: str = "") -> None:
    """Run ``meshflight check case.toml --json`` on ``text`` in a fresh directory and assert the contract."""
    cwd = os.getcwd()
    with tempfile.TemporaryDirectory(prefix="mf-fuzz-") as d:
        path = os.path.join(d, "case.toml")
        with open(path, "w", encoding="utf-8", errors="surrogatepass") as f:
            f.write(text)
        old = signal.signal(signal.SIGALRM, _alarm)
        signal.setitimer(signal.ITIMER_REAL, CASE_SECONDS)
        t0 = time.perf_counter()
        try:
            os.chdir(d)
            with _capture_stderr() as err, contextlib.redirect_stdout(open(os.devnull, "w")) as out:
                try:
                    rc = main(["check", path, "--json"])
                except _Hang:
                    rc = "hang"
                finally:
                    out.close()
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old)
            os.chdir(cwd)
        dt = time.perf_counter() - t0
        stray = sorted(set(os.listdir(d)) - {"case.toml"})
    lines = [ln for ln in err.getvalue().splitlines() if ln.strip()]
    ok = (rc == 0 and not lines) or (rc == 2 and len(lines) == 1 and lines[0].startswith("meshflight: error: "))
    assert ok and dt <= CASE_SECONDS and not stray, (
        f"{label}: rc={rc} after {dt:.1f} s, stray={stray}, stderr={err.getvalue().strip()[:400]!r}")


# -- values ---------------------------------------------------------------------------------------------
KEY_TEXT = st.text(st.characters(codec="utf-8", exclude_categories=("Cs",)), max_size=8)
keys = st.sampled_from(KEYS + ["seed", "gain", "tua", "kindd", "extra"]) | KEY_TEXT
scalars = st.one_of(
    st.sampled_from(EXTREME + TYPES),
    st.integers(),
    st.integers(min_value=-(10 ** 45), max_value=10 ** 45),
    st.floats(),                                           # subnormals, ±0.0, ±inf, NaN included
    st.booleans(),
    st.sampled_from(["", "x", "a.b.c", "💥", "v0.position", "k1.y"]) | st.text(max_size=12),
)
values = st.recursive(
    scalars | st.sampled_from(WRONG).map(copy.deepcopy),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(keys, children, max_size=5),
    max_leaves=20,
)


# -- mutations of the parsed tree -------------------------------------------------------------------------
IDX = st.integers(min_value=0, max_value=10 ** 6)         # a path's index, taken modulo the paths present
doc_ops = st.one_of(
    st.tuples(st.just("set"), IDX, values),
    st.tuples(st.just("delete"), IDX),
    st.tuples(st.just("nest"), IDX, st.sampled_from([3, 11, 20, 60, 200])),
    st.tuples(st.just("add_key"), IDX, keys, values),
    st.tuples(st.just("duplicate"), IDX),
    st.tuples(st.just("scale"), IDX, st.integers(min_value=-320, max_value=320)),
    st.tuples(st.just("truncate"), IDX, st.integers(min_value=0, max_value=10), scalars),
    st.tuples(st.just("negate"), IDX),
    st.tuples(st.just("stringify"), IDX),
    st.tuples(st.just("boolify"), IDX),
)


def apply_doc_ops(doc: dict, ops) -> dict:
    doc = json.loads(json.dumps(doc))                      # deep copy (the shipped files are JSON-able)
    for op in ops:
        paths = [p for p in _paths(doc) if p]
        if not paths:
            break
        kind, path = op[0], paths[op[1] % len(paths)]
        parent, v = _get(doc, path[:-1]), _get(doc, path)
        if kind == "set":
            _set(doc, path, copy.deepcopy(op[2]))          # drawn values stay intact for the report
        elif kind == "delete":
            if isinstance(parent, dict):
                del parent[path[-1]]
            else:
                parent.pop(path[-1])
        elif kind == "nest":
            _set(doc, path, _nest(v, op[2]))
            break                                          # nothing walks the nested value again
        elif kind == "add_key":
            target = parent if isinstance(parent, dict) else v if isinstance(v, dict) else None
            if target is not None:
                target[op[2]] = copy.deepcopy(op[3])
        elif kind == "duplicate" and isinstance(parent, list):
            parent.append(json.loads(json.dumps(v)))
        elif kind == "scale" and isinstance(v, (int, float)) and not isinstance(v, bool):
            try:
                _set(doc, path, v * 10 ** op[2] if isinstance(v, int) and op[2] >= 0 else float(v) * 10.0 ** op[2])
            except OverflowError:
                _set(doc, path, math.inf if v > 0 else -math.inf)
        elif kind == "truncate" and isinstance(v, list):
            _set(doc, path, v[: op[2]] + [op[3]])
        elif kind == "negate" and isinstance(v, (int, float)) and not isinstance(v, bool):
            _set(doc, path, -v)
        elif kind == "stringify" and not isinstance(v, (dict, list)):
            _set(doc, path, str(v))
        elif kind == "boolify":
            _set(doc, path, bool(v) if not isinstance(v, float) or not math.isnan(v) else True)
    return doc


# -- damage to the text -----------------------------------------------------------------------------------
JUNK = st.text(alphabet='[]{}="\'#.,\\\n\t\x00é💥0123456789e-+truefalsinf', min_size=1, max_size=16)
text_ops = st.one_of(
    st.tuples(st.just("cut"), IDX),
    st.tuples(st.just("drop"), IDX, st.integers(1, 60)),
    st.tuples(st.just("dup"), IDX, st.integers(1, 60), st.integers(1, 3)),
    st.tuples(st.just("junk"), IDX, st.integers(0, 40), JUNK),
    st.tuples(st.just("move_line"), IDX, IDX),
    st.tuples(st.just("deep"), IDX, st.sampled_from([50, 2000, 20000]), st.sampled_from(["[", "{a="])),
)


def apply_text_ops(text: str, ops) -> str:
    for op in ops:
        if not text:
            return "="
        kind, i = op[0], op[1] % len(text)
        if kind == "cut":
            text = text[:i]
        elif kind == "drop":
            text = text[:i] + text[i + op[2]:]
        elif kind == "dup":
            j = min(len(text), i + op[2])
            text = text[:j] + text[i:j] * op[3] + text[j:]
        elif kind == "junk":
            text = text[:i] + op[3] + text[i + op[2]:]
        elif kind == "move_line":
            lines = text.splitlines(keepends=True)
            k, m = op[1] % len(lines), op[2] % len(lines)
            line = lines.pop(k)
            lines.insert(m, line if line.endswith("\n") else line + "\n")
            text = "".join(lines)
        elif kind == "deep":
            closer = {"[": "]", "{a=": "}"}[op[3]]
            text = text[:i] + "\ndeep = " + op[3] * op[2] + "1" + closer * op[2] + "\n" + text[i:]
    return text


# -- whole documents --------------------------------------------------------------------------------------
blocks = st.lists(
    st.fixed_dictionaries(
        {"name": st.sampled_from(["b0", "b1", "b2", "v0", "k1", "ch"]) | st.text(max_size=6),
         "type": st.sampled_from(TYPES) | scalars},
        optional={"params": st.dictionaries(st.sampled_from(KEYS), values, max_size=4),
                  "inputs": values, "outputs": values}),
    min_size=1, max_size=4)
connections = st.lists(st.fixed_dictionaries(
    {"from": st.sampled_from(["b0.y", "b1.y", "v0.position", "k1.y", "x"]) | st.text(max_size=6),
     "to": st.sampled_from(["b0.u", "b1.u", "v0.u", "k1.u", "x"]) | st.text(max_size=6)},
    optional={"delay": values, "extra": values}), max_size=4)
documents = st.builds(
    lambda top, b, c: {**top, **({"blocks": b} if b else {}), **({"connections": c} if c else {})},
    st.dictionaries(keys, values, min_size=1, max_size=6),
    st.none() | blocks,
    st.none() | connections,
)
TOKENS = ["[", "]", "[[", "]]", "{", "}", "=", ",", ".", "\n", " ", '"', "'", "#", "blocks", "connections",
          "name", "type", "params", "pattern", "kind", "1", "-1", "1e400", "nan", "inf", "true", "0x1F",
          "1979-05-27", '"""', "'''", "\\", "\x00", "é", "💥", "LagVehicle"]
token_soup = st.lists(st.sampled_from(TOKENS), max_size=60).map("".join)


def _rel(p: str) -> str:
    return os.path.relpath(p, ROOT)


# -- the tests --------------------------------------------------------------------------------------------
def _mutated_tree(src, ops):
    check_contract(dumps(apply_doc_ops(PARSED[src], ops)), f"{_rel(src)} + {ops!r}"[:600])


def _damaged_text(src, ops):
    check_contract(apply_text_ops(TEXTS[src], ops), f"{_rel(src)} + {ops!r}"[:600])


def _random_document(doc, soup):
    check_contract(dumps(doc), f"document {doc!r}"[:600])
    check_contract(soup, f"tokens {soup!r}"[:600])


SRC = st.sampled_from(SHIPPED)


@_settings(FAST)
@given(src=SRC, ops=st.lists(doc_ops, min_size=1, max_size=4))
def test_hypothesis_mutated_topologies(src, ops):
    _mutated_tree(src, ops)


@_settings(FAST)
@given(src=SRC, ops=st.lists(text_ops, min_size=1, max_size=3))
def test_hypothesis_damaged_text(src, ops):
    _damaged_text(src, ops)


@_settings(FAST)
@given(doc=documents, soup=token_soup)
# found by this test: a key holding a carriage return (or \u2028, \x85 ...) split the error into two lines
@example(doc={"\r": {"name": [], "type": 9007199254740993}}, soup="")
@example(doc={"blocks": [{"name": "b\u2028\x85", "type": "LagVehicle\x0b"}]}, soup="[\r]")
def test_hypothesis_random_documents(doc, soup):
    _random_document(doc, soup)


@pytest.mark.filterwarnings("error::RuntimeWarning")
@_settings(FAST // 2)
@given(src=SRC, ops=st.lists(doc_ops, min_size=1, max_size=3))
def test_hypothesis_api_load(src, ops):
    # the same inputs through meshflight.load(text=...): a Diagram or a MeshflightError, no numpy warning
    import meshflight as mf
    text = dumps(apply_doc_ops(PARSED[src], ops))
    try:
        mf.load(text=text)
    except mf.MeshflightError as e:
        assert str(e).strip()


@pytest.mark.slow
@_settings(SLOW)
@given(src=SRC, ops=st.lists(doc_ops, min_size=1, max_size=6))
def test_hypothesis_mutated_topologies_large_budget(src, ops):
    _mutated_tree(src, ops)


@pytest.mark.slow
@_settings(SLOW)
@given(src=SRC, ops=st.lists(text_ops, min_size=1, max_size=4))
def test_hypothesis_damaged_text_large_budget(src, ops):
    _damaged_text(src, ops)


@pytest.mark.slow
@_settings(SLOW)
@given(doc=documents, soup=token_soup)
def test_hypothesis_random_documents_large_budget(doc, soup):
    _random_document(doc, soup)
