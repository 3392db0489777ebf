"""``meshflight reproduce``: compute the thesis targets; the table goes to ``--out DIR`` (``--docs``: the checkout's docs).

Targets live in one module per thesis chapter (``meshflight.targets_ch2`` …
``targets_ch6``), each exporting ``TARGETS``, a list of :class:`Target`.
A target computes its meshflight value from shipped topologies and solvers
and says whether it is within the tolerance of
``shared/reference/thesis-targets.md``.
"""
from __future__ import annotations

import importlib
import json
import os
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Callable

CHAPTER_MODULES = ("targets_ch2", "targets_ch3", "targets_ch4", "targets_ch5", "targets_ch6")


@dataclass
class Target:
    """One reproduction target.

    Attributes
    ----------
    id : str
        Thesis target id, e.g. ``"2.1"``.
    quantity : str
        What is compared.
    thesis : str
        The thesis value as printed.
    compute : callable
        ``compute() -> (meshflight_value: str, ok: bool | None[, numbers])``; ``ok`` is
        None for qualitative targets reported without a verdict; the optional
        ``numbers`` are the full-precision values behind the sentence
        (:mod:`meshflight.reproduce_values`).
    command : str
        The command a user runs to see the number.
    tolerance : str
    """

    id: str
    quantity: str
    thesis: str
    compute: Callable[[], tuple[str, bool | None]]
    command: str
    tolerance: str = "1 % on norms, 3 % on frequencies"


@dataclass
class Outcome:
    """A computed target: the sentence, the verdict and (optionally) the numbers behind the sentence."""

    target: Target
    meshflight: str
    ok: bool | None
    seconds: float
    error: str = ""
    numbers: list | None = None

    def row(self) -> dict[str, Any]:
        """The JSON row: the sentence beside numeric fields (:func:`meshflight.reproduce_values.values`)."""
        from meshflight.reproduce_values import values
        vals = values(self)
        first = vals[0] if vals else {}
        return {"id": self.target.id, "quantity": self.target.quantity, "thesis": self.target.thesis,
                "meshflight": self.meshflight, "ok": self.ok, "command": self.target.command,
                "tolerance": self.target.tolerance, "seconds": round(self.seconds, 2),
                "value": first.get("value"), "thesis_value": first.get("thesis"), "unit": first.get("unit"),
                "tolerance_rel": first.get("tolerance_rel"), "values": vals,
                **({"error": self.error} if self.error else {})}


def all_targets() -> list[Target]:
    """Every target of every chapter module that is present, in id order."""
    out: list[Target] = []
    for mod in CHAPTER_MODULES:
        try:
            m = importlib.import_module(f"meshflight.{mod}")
        except ModuleNotFoundError as e:
            if e.name == f"meshflight.{mod}":
                continue
            raise
        out.extend(m.TARGETS)

    def key(t: Target):
        return tuple(int(x) if x.isdigit() else x for x in t.id.split("."))
    return sorted(out, key=key)


def run_targets(only: list[str] | None = None, progress: bool = True) -> list[Outcome]:
    """Compute the targets (all, or the ids in ``only``).

    Progress goes to the command's renderer (:mod:`meshflight.progress`): one
    kept line per target and, while one runs (5.5 takes minutes), its stage
    every few seconds.  Outside a command, ``progress`` prints the lines on stderr.
    """
    from meshflight.errors import MeshflightError
    from meshflight.progress import current
    targets = all_targets()
    if only:
        known = {t.id for t in targets}
        unknown = [i for i in only if i not in known]
        if unknown:
            raise MeshflightError(f"unknown target id {unknown[0]!r} (known: {', '.join(sorted(known))})")
        targets = [t for t in targets if t.id in only]
    shown = current()
    outcomes = []
    for i, t in enumerate(targets, 1):
        line = f"reproduce [{i}/{len(targets)}] {t.id} {t.quantity[:60]} ..."
        if shown is not None:
            shown("reproduce", i - 1, len(targets), f"target {t.id}")
            shown.message(line)
        elif progress:
            sys.stderr.write(line + "\n")
            sys.stderr.flush()
        t0 = time.monotonic()
        try:
            got = t.compute()
            val, ok = got[0], got[1]
            extra = got[2] if len(got) > 2 else None
            outcomes.append(Outcome(t, str(val), None if ok is None else bool(ok), time.monotonic() - t0,
                                    numbers=extra))
        except MeshflightError as e:
            outcomes.append(Outcome(t, "error", False, time.monotonic() - t0, str(e)))
    if shown is not None:
        shown("reproduce", len(targets), len(targets), "done")
    return outcomes


def markdown(outcomes: list[Outcome], figures: list[str] | None = None) -> str:
    """The reproduction table as Markdown."""
    lines = ["# Reproduction of the thesis targets", "",
             "Generated by `meshflight reproduce`; thesis values from P. Seiler, *Coordinated Control of "
             "Unmanned Aerial Vehicles* (2001), as listed in `shared/reference/thesis-targets.md`.", "",
             "| id | quantity | thesis | meshflight | within tolerance | command |", "|---|---|---|---|---|---|"]
    cell = lambda text: str(text).replace("|", "\\|")   # a literal | (|S(jω)|) would split the cell
    for o in outcomes:
        verdict = {True: "yes", False: "**no**", None: "(qualitative)"}[o.ok]
        val = o.meshflight + (f" ({o.error})" if o.error else "")
        lines.append(f"| {o.target.id} | {cell(o.target.quantity)} | {cell(o.target.thesis)} | {cell(val)} | "
                     f"{verdict} | `{o.target.command}` |")
    lines += ["", f"{sum(o.ok is True for o in outcomes)} of {len(outcomes)} targets within tolerance, "
              f"{sum(o.ok is None for o in outcomes)} qualitative.", ""]
    if figures:
        lines += ["## Figures", ""]
        for f in figures:
            lines += [f"![{os.path.splitext(os.path.basename(f))[0]}](figures/{os.path.basename(f)})", ""]
    return "\n".join(lines)


def _checkout_docs() -> str:
    """``docs/`` of the development checkout this module runs from (``--docs``), or a MeshflightError."""
    from meshflight.errors import MeshflightError
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    docs = os.path.join(repo, "docs")
    if not (os.path.isfile(os.path.join(docs, "reproduction.md")) and os.path.exists(os.path.join(repo, "pyproject.toml"))):
        raise MeshflightError("--docs regenerates docs/reproduction.md of a development checkout; this meshflight is "
                              f"installed from {repo}, which has none (use --out DIR)")
    return docs


def _destination(args) -> str | None:
    """The Markdown file to write: ``--docs`` → the checkout's docs/reproduction.md, ``--output`` as given,
    ``--out DIR``/reproduction.md; without them out/reproduce/reproduction.md, or None (nothing written)
    with ``--json`` or ``--only``."""
    from meshflight.errors import MeshflightError
    if getattr(args, "docs", False):
        if args.json or args.only:
            raise MeshflightError("--docs regenerates the whole table: not with --json or --only")
        return os.path.join(_checkout_docs(), "reproduction.md")
    if args.output:
        return os.path.abspath(args.output)
    if getattr(args, "out", None):
        return os.path.abspath(os.path.join(args.out, "reproduction.md"))
    if args.json or args.only:
        return None
    return os.path.abspath(os.path.join("out", "reproduce", "reproduction.md"))


def _check_writable(out: str) -> None:
    """Refuse, before minutes of work, a table path that is a folder or lies under a file or a read-only folder."""
    from meshflight.errors import MeshflightError
    if os.path.isdir(out):
        raise MeshflightError("output path is a folder; give a file name", file=out)
    probe = os.path.dirname(out)
    while not os.path.exists(probe):
        probe = os.path.dirname(probe)
    if not os.path.isdir(probe) or not os.access(probe, os.W_OK | os.X_OK):
        raise MeshflightError(f"cannot write the reproduction table: {probe!r} is not a writable folder", file=out)


def _write(out: str, outcomes: list[Outcome], figdir: str, started: float = 0.0) -> None:
    # only the figures this run drew: docs/figures also holds other pages' figures (docs/nonlinear.md's)
    figures = sorted(f for f in os.listdir(figdir) if f.endswith(".png")
                     and os.path.getmtime(os.path.join(figdir, f)) >= started - 1.0) if os.path.isdir(figdir) else []
    os.makedirs(os.path.dirname(out), exist_ok=True)
    tmp = out + ".tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(markdown(outcomes, figures))
    os.replace(tmp, out)


def reproduce_command(args) -> int:
    """``meshflight reproduce``: the targets; files only where the user says (``--out``, ``--docs``).

    ``--json`` and ``--only`` write nothing: the figures the targets draw go to a
    temporary folder that is removed.
    """
    import tempfile
    out = _destination(args)
    if out is not None:
        _check_writable(out)
    scratch = tempfile.TemporaryDirectory(prefix="meshflight-reproduce-") if out is None else None
    figdir = scratch.name if scratch else os.path.join(os.path.dirname(out), "figures")
    saved = os.environ.get("MESHFLIGHT_FIGURES")
    os.environ["MESHFLIGHT_FIGURES"] = figdir
    try:
        started = time.time()
        outcomes = run_targets(args.only, progress=True)
        if out is not None:
            _write(out, outcomes, figdir, started)
    finally:
        if saved is None:
            os.environ.pop("MESHFLIGHT_FIGURES", None)
        else:
            os.environ["MESHFLIGHT_FIGURES"] = saved
        if scratch is not None:
            scratch.cleanup()
    if args.json:
        print(json.dumps([o.row() for o in outcomes]))
    else:
        for o in outcomes:
            mark = {True: "ok ", False: "NO ", None: " ~ "}[o.ok]
            print(f"{mark} {o.target.id:>4}  {o.target.quantity[:50]:<50} thesis {o.target.thesis:<24} "
                  f"meshflight {o.meshflight}")
        if out is not None:
            print(f"wrote {out} (figures in {figdir})")
    return 0 if all(o.ok is not False for o in outcomes) else 1
