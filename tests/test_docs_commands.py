"""The documentation's commands, run: their numbers cannot drift from the tool (issue 17, item 7).

Every ```` ```console ```` block of README.md and docs/tutorial.md is a test:

* a line starting with ``$ `` is a shell command (``meshflight`` is the one
  of this interpreter); the commands of a block run in order in one scratch
  folder that holds only a ``topologies`` link to the shipped files, with
  progress off (``MESHFLIGHT_PROGRESS=0``);
* the lines after it are expected on its stdout, in order, other lines in
  between allowed; ``...`` stands for anything, a line ending in ``...`` is
  matched by its beginning, and a comment after two spaces and ``#`` is
  ignored;
* a line matches when its words agree and every number agrees with the
  printed one to its last printed digit (one unit there: rounding, not drift);
* ``<!-- doctest: slow -->`` just above the fence marks the block slow,
  ``<!-- doctest: skip -->`` leaves it out.

The tutorial's blocks must also leave nothing in the working folder but
``out/`` (it tells the user to work there).
"""
from __future__ import annotations

import os
import pathlib
import re
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
DOCS = ("README.md", "docs/tutorial.md")
NUMBER = re.compile(r"(?<![\w.])[-+−]?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?(?![\w])")


def blocks(relpath: str) -> list[dict]:
    """The console blocks of a document: ``{"line", "marks", "steps": [(command, [expected lines])]}``."""
    lines = (ROOT / relpath).read_text(encoding="utf-8").splitlines()
    out, k = [], 0
    while k < len(lines):
        if lines[k].strip() == "```console":
            prev = lines[k - 1].strip() if k else ""
            marks = set(re.findall(r"<!--\s*doctest:\s*(\w+)\s*-->", prev))
            start, steps, k = k + 1, [], k + 1
            while k < len(lines) and lines[k].strip() != "```":
                text = _strip_comment(lines[k])
                if text.startswith("$ "):
                    steps.append((text[2:].strip(), []))
                elif steps and text.strip():
                    steps[-1][1].append(text)
                k += 1
            out.append({"line": start, "marks": marks, "steps": steps})
        k += 1
    return out


def _strip_comment(line: str) -> str:
    m = re.search(r"\s{2,}#\s", line)
    return line[:m.start()].rstrip() if m else line.rstrip()


def _numbers(text: str) -> list[str]:
    return NUMBER.findall(text)


def _skeleton(text: str) -> str:
    return " ".join(NUMBER.sub("#", text).split())


def _close(got: str, want: str) -> bool:
    g, w = float(got.replace("−", "-")), float(want.replace("−", "-"))
    mant, _, exp = want.lower().lstrip("+-−").partition("e")
    decimals = len(mant.partition(".")[2])
    unit = 10.0 ** (int(exp or 0) - decimals)          # one unit in the last printed digit
    return abs(g - w) <= unit * (1 + 1e-9)


def line_matches(got: str, want: str) -> bool:
    """``want`` (a documented line) against ``got`` (a printed line)."""
    if want.endswith("..."):
        head = want[:-3].rstrip()
        nums = _numbers(head)
        sk = _skeleton(head)
        gsk = _skeleton(got)
        if not gsk.startswith(sk.rstrip("#").rstrip()) and not gsk.startswith(sk):
            return False
        gn = _numbers(got)[:len(nums)]
        return len(gn) == len(nums) and all(_close(a, b) for a, b in zip(gn, nums))
    if _skeleton(got) != _skeleton(want):
        return False
    return all(_close(a, b) for a, b in zip(_numbers(got), _numbers(want)))


def check_output(got: str, expected: list[str]) -> str | None:
    """None when the expected lines appear in order in ``got``; else the first one that does not."""
    lines = [ln.rstrip() for ln in got.splitlines()]
    k = 0
    for want in expected:
        if want.strip() == "...":
            continue
        while k < len(lines) and not line_matches(lines[k], want):
            k += 1
        if k == len(lines):
            return want
        k += 1
    return None


def _cases():
    for doc in DOCS:
        for b in blocks(doc):
            if "skip" in b["marks"]:
                continue
            marks = [pytest.mark.slow] if "slow" in b["marks"] else []
            yield pytest.param(doc, b, id=f"{doc}:{b['line']}", marks=marks)


@pytest.mark.parametrize("doc, block", list(_cases()))
def test_documented_commands_print_the_documented_numbers(tmp_path, doc, block):
    os.symlink(ROOT / "topologies", tmp_path / "topologies")
    env = dict(os.environ, MESHFLIGHT_PROGRESS="0",
               PATH=os.path.dirname(sys.executable) + os.pathsep + os.environ.get("PATH", ""))
    for command, expected in block["steps"]:
        p = subprocess.run(["bash", "-c", command], cwd=tmp_path, env=env, capture_output=True, text=True,
                           timeout=900)
        assert p.returncode == 0, f"{doc}:{block['line']}: `{command}` failed: {p.stderr[-800:]}"
        missing = check_output(p.stdout, expected)
        assert missing is None, (f"{doc}:{block['line']}: `{command}` did not print\n  {missing}\n"
                                 f"it printed:\n{p.stdout[-3000:]}")
    if doc == "docs/tutorial.md":
        left = sorted(set(os.listdir(tmp_path)) - {"topologies", "out"})
        assert left == [], f"the tutorial leaves {left} in the working folder"


# -- the matcher itself (a test that cannot fail is a defect) ------------------------------------
def test_matcher_accepts_rounding_and_refuses_drift():
    assert line_matches("  v5: peak spacing error 2.629, peak control 3.754",
                        "v5: peak spacing error 2.629, peak control 3.754")
    assert line_matches("γ(0) = 0.66064", "γ(0) = 0.66063")              # one unit in the last digit
    assert not line_matches("γ(0) = 0.66066", "γ(0) = 0.66063")          # three units: drift
    assert not line_matches("v5: peak spacing error 2.629", "v4: peak spacing error 2.629")
    assert line_matches('{"a": 1.2102758188114142, "b": 3}', '{"a": 1.2102758188114142, ...')
    assert not line_matches('{"a": 1.2102758, "b": 3}', '{"a": 1.2102758188114142, ...')
    assert check_output("x 1\ny 2\nz 3\n", ["x 1", "...", "z 3"]) is None
    assert check_output("x 1\ny 2\n", ["y 2", "x 1"]) == "x 1"            # order matters
    assert _strip_comment("$ meshflight run T      # a note") == "$ meshflight run T"


def test_docgen_refuses_a_file_without_markers_and_writes_nothing(tmp_path, capsys):
    from meshflight import docgen
    f = tmp_path / "notes.md"
    f.write_text("no markers here\n")
    assert docgen.main([str(f)]) == 2 and docgen.main([str(tmp_path / "missing.md")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "no generated-reference markers" in err[0] and "No such file" in err[1]
    assert f.read_text() == "no markers here\n" and sorted(os.listdir(tmp_path)) == ["notes.md"]
