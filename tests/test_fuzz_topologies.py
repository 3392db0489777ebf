"""Seeded mutation fuzzing of the shipped topologies (issue 18).

Property: ``meshflight check`` on a mutated topology either succeeds (exit 0)
or prints exactly one ``meshflight: error:`` line and exits 2 — never an
internal error, a traceback, or a hang.  The mutations are the classes the
issue's fuzzer reported: structural edits (delete, duplicate, retype a key),
wrong value types, extreme numbers (huge and subnormal, ±inf, NaN, huge
counts), booleans for numbers, deep nesting, unknown keys, and text damage
(cut, duplicated or corrupted characters).  Everything is drawn from
``random.Random(seed)``, so a failure names its seed and case and reproduces.

A tenth of the cases are random documents over the topology vocabulary
rather than mutations.  The default budget (``FAST_CASES`` = 400 through the
CLI's ``main``, 150 through ``load(text=...)``, 40 short runs with a log) takes
about 10 s; ``pytest --runslow`` adds ``SLOW_CASES`` = 10 000 (about 50 s).
"""
from __future__ import annotations

import copy
import glob
import json
import math
import os
import random
import time
import tomllib

import pytest

from meshflight.cli import main

ROOT = os.path.join(os.path.dirname(__file__), "..", "topologies")
SHIPPED = sorted(glob.glob(os.path.join(ROOT, "thesis", "*.toml"))
                 + glob.glob(os.path.join(ROOT, "examples", "*.toml")))
FAST_CASES, SLOW_CASES = 400, 10_000
SEED = 18                      # issue 18
CASE_SECONDS = 30.0            # the "hang": over 30 s for one case

EXTREME = [0, -1, 1, 2, 7, 10 ** 6, 2 ** 31, 2 ** 53, 2 ** 53 + 1, 10 ** 40, 10 ** 400, -(10 ** 30),
           0.0, -0.0, 0.5, 0.7, -1.5, 1e-300, 1e-320, 5e-324, 1e300, -1e308, 1e308,
           math.inf, -math.inf, math.nan, True, False]
WRONG = ["", "x", "LagVehicle", "v0.position", "a.b.c", "💥", [], [1], [True], ["x"], [[1, 2], [3]], {},
         {"x": 1}, {"type": "Gain"}, [{"name": "q"}], [1, "a", True]]


# -- a small TOML writer (inline tables; enough to round-trip the shipped files) -----------------------
def _key(k: str) -> str:
    return json.dumps(str(k), ensure_ascii=False)


def _val(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v) if v.bit_length() < 13000 else "1" + "0" * 4400
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(_val(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_val(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def dumps(doc: dict) -> str:
    return "\n".join(f"{_key(k)} = {_val(v)}" for k, v in doc.items()) + "\n"


# -- mutations ------------------------------------------------------------------------------------------
def _paths(obj):
    stack = [(obj, ())]
    while stack:
        v, path = stack.pop()
        yield path
        if len(path) < 40:
            items = v.items() if isinstance(v, dict) else enumerate(v) if isinstance(v, list) else ()
            stack.extend((x, path + (k,)) for k, x in items)


def _get(obj, path):
    for p in path:
        obj = obj[p]
    return obj


def _set(obj, path, value):
    _get(obj, path[:-1])[path[-1]] = value


def _pick(rng, values):
    # a fresh copy: the shared lists and tables in WRONG must not grow from one case to the next
    return copy.deepcopy(rng.choice(values))


def _nest(v, depth):
    for _ in range(depth):
        v = [v] if depth % 2 else {"a": v}
    return v


def mutate_doc(doc: dict, rng: random.Random) -> dict:
    """One to three structural or value mutations of a parsed topology."""
    doc = json.loads(json.dumps(doc))          # deep copy (the shipped files hold only JSON-able values)
    for _ in range(rng.randint(1, 3)):
        paths = [p for p in _paths(doc) if p]
        if not paths:
            break
        path = rng.choice(paths)
        op = rng.random()
        parent = _get(doc, path[:-1])
        if op < 0.30:
            _set(doc, path, rng.choice(EXTREME))
        elif op < 0.50:
            _set(doc, path, _pick(rng, WRONG))
        elif op < 0.60:
            if isinstance(parent, dict):
                del parent[path[-1]]
            else:
                parent.pop(path[-1])
        elif op < 0.68:
            _set(doc, path, _nest(_get(doc, path), rng.choice([3, 11, 20, 60])))
            break                              # nothing walks the nested value again
        elif op < 0.76 and isinstance(parent, dict):
            name = rng.choice(["seed", "gain", "tua", "kindd", "extra", str(path[-1]) + "_"])
            parent[name] = _pick(rng, EXTREME + WRONG)
        elif op < 0.84 and isinstance(parent, list):
            parent.append(json.loads(json.dumps(parent[path[-1]])))
        elif op < 0.92:
            v = _get(doc, path)
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                _set(doc, path, rng.choice([v * 10 ** rng.randint(1, 12), -v, float(v) + 0.5 if abs(v) < 1e300 else v,
                                            bool(v), str(v), [v]]))
            elif isinstance(v, list) and v:
                _set(doc, path, v[: rng.randrange(len(v))] + [rng.choice(EXTREME)])
            else:
                _set(doc, path, _pick(rng, EXTREME + WRONG))
        else:
            _set(doc, path, _pick(rng, [True, False, [True, 1.0], [0.05, False]]))
    return doc


def mutate_text(text: str, rng: random.Random) -> str:
    """Damage the text itself: cut it, drop, duplicate or corrupt a span."""
    if not text:
        return "="
    i = rng.randrange(len(text))
    j = min(len(text), i + rng.randint(1, 40))
    op = rng.randrange(6)
    if op == 5:                                # nesting far deeper than any writer would produce
        d = rng.choice([50, 2000, 20000])
        opener, closer = rng.choice([("[", "]"), ("{a=", "}")])
        return text[:i] + "\ndeep = " + opener * d + "1" + closer * d + "\n" + text[i:]
    if op == 0:
        return text[:i]
    if op == 1:
        return text[:i] + text[j:]
    if op == 2:
        return text[:j] + text[i:j] * rng.randint(1, 3) + text[j:]
    if op == 3:
        junk = "".join(rng.choice('[]{}="\'#.,\\\n\t\x00é💥0123456789e-+') for _ in range(rng.randint(1, 12)))
        return text[:i] + junk + text[j:]
    lines = text.splitlines(keepends=True)
    k = rng.randrange(len(lines))
    return "".join(lines[:k] + lines[k + 1:] + [lines[k]])


KEYS = ["name", "type", "params", "blocks", "connections", "from", "to", "pattern", "kind", "followers", "rows",
        "cols", "spacing", "lambda", "vehicle", "controller", "leader", "channel", "analysis", "inputs", "outputs",
        "formation", "sample_time", "t_final", "num", "den", "tau", "p", "policy", "steps", "size", "x0", "signal"]
TYPES = ["LagVehicle", "TransferFunction", "BernoulliChannel", "DelayChannel", "Gain", "Sum", "Mux", "FMU",
         "MJLSController", "predecessor", "mesh_predecessor", "uav_mesh_leader", "v0.position", "k1.y"]


def random_value(rng: random.Random, depth: int = 0):
    r = rng.random()
    if depth > 3 or r < 0.35:
        return _pick(rng, EXTREME + WRONG + TYPES)
    if r < 0.65:
        return [random_value(rng, depth + 1) for _ in range(rng.randint(0, 4))]
    return {rng.choice(KEYS): random_value(rng, depth + 1) for _ in range(rng.randint(0, 5))}


def random_document(rng: random.Random) -> dict:
    """A random TOML document over the topology vocabulary (no shipped file behind it)."""
    doc = {rng.choice(KEYS): random_value(rng) for _ in range(rng.randint(1, 6))}
    if rng.random() < 0.5:
        doc["blocks"] = [{"name": f"b{i}", "type": rng.choice(TYPES),
                          "params": {rng.choice(KEYS): random_value(rng, 2) for _ in range(rng.randint(0, 3))}}
                         for i in range(rng.randint(1, 4))]
    return doc


def cases(n: int, seed: int):
    rng = random.Random(seed)
    docs = {p: open(p, encoding="utf-8").read() for p in SHIPPED}
    parsed = {p: tomllib.loads(t) for p, t in docs.items()}
    for k in range(n):
        src = rng.choice(SHIPPED)
        r = rng.random()
        if r < 0.1:
            src, text = "<random>", dumps(random_document(rng))
        elif r < 0.35:
            text = mutate_text(docs[src], rng)
        else:
            text = dumps(mutate_doc(parsed[src], rng))
        yield k, os.path.relpath(src, ROOT) if src != "<random>" else src, text


def _run(n: int, seed: int, tmp_path, capsys):
    failures, slowest = [], (0.0, None)
    path = tmp_path / "case.toml"
    for k, src, text in cases(n, seed):
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
        t0 = time.perf_counter()
        rc = main(["check", str(path), "--json"])
        dt = time.perf_counter() - t0
        slowest = max(slowest, (dt, k))
        out = capsys.readouterr()
        lines = [ln for ln in out.err.splitlines() if ln.strip()]
        ok = (rc == 0 and not lines) or (rc == 2 and len(lines) == 1 and lines[0].startswith("meshflight: error: "))
        stray = sorted(set(os.listdir(tmp_path)) - {"case.toml"} - {f for f in os.listdir(tmp_path)
                                                                     if f.startswith("failure_")})
        if not ok or dt > CASE_SECONDS or stray:
            failures.append(f"seed {seed} case {k} (from {src}, {dt:.1f} s): rc={rc} {out.err.strip()[:300]}")
            (tmp_path / f"failure_{k}.toml").write_text(text, encoding="utf-8", errors="surrogatepass")
    assert not failures, f"{len(failures)} of {n} cases broke the contract:\n" + "\n".join(failures[:20])
    return slowest


def test_mutation_round_trip_is_exact():
    # the writer reproduces every shipped file exactly, so a mutation is the only change a case makes
    for p in SHIPPED:
        doc = tomllib.load(open(p, "rb"))
        assert tomllib.loads(dumps(doc)) == doc, p


def test_fuzz_check_never_escapes_the_error_family(tmp_path, capsys):
    t0 = time.perf_counter()
    _run(FAST_CASES, SEED, tmp_path, capsys)
    assert time.perf_counter() - t0 < 60.0


@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_fuzzed_documents_through_the_api(capsys):
    # the same property through meshflight.load(text=...): a Diagram or a MeshflightError, nothing else,
    # and no numpy RuntimeWarning printed on the way (issue 18, den = [1e-320, 1.0])
    import meshflight as mf
    for k, src, text in cases(150, SEED + 1):
        try:
            mf.load(text=text)
        except mf.MeshflightError as e:
            assert str(e).strip(), (k, src)
        except Exception as e:  # pragma: no cover - the failure message is the point
            pytest.fail(f"seed {SEED + 1} case {k} (from {src}): {type(e).__name__}: {e}"[:500])


def test_fuzzed_runs_fail_cleanly(tmp_path):
    # the mutated topologies that load, run for 20 steps with a log: a result or a MeshflightError, and a
    # failed run leaves no log (issue 18: "4 failed runs left their MCAP log behind")
    import meshflight as mf
    ran = 0
    for k, src, text in cases(400, SEED + 2):
        try:
            d = mf.load(text=text)
        except mf.MeshflightError:
            continue
        log = tmp_path / f"run{k}.mcap"
        try:
            mf.simulate(d, 20 * d.sample_time, log=str(log), progress=False)
            assert log.exists()
            log.unlink()
        except mf.MeshflightError:
            pass
        except Exception as e:  # pragma: no cover
            pytest.fail(f"seed {SEED + 2} case {k} (from {src}): {type(e).__name__}: {e}"[:500])
        assert os.listdir(tmp_path) == [], (k, src, os.listdir(tmp_path))
        ran += 1
        if ran == 40:
            break
    assert ran == 40


@pytest.mark.slow
def test_fuzz_check_large_budget(tmp_path, capsys):
    _run(SLOW_CASES, SEED * 1000, tmp_path, capsys)
