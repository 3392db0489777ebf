"""The ``meshflight`` command line's arguments: the parser, its subcommands and their value types.

Split from :mod:`meshflight.cli` (which runs the commands); a bad value is
one line on stderr and exit 2 (:class:`_Parser`).
"""
from __future__ import annotations

import argparse
import math
import sys

EXIT_USAGE = 2


def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = -1.0
    if not v > 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"--time-limit {text!r}: expected a positive number of seconds")
    return v


def _workers(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = -1
    if n < 0:
        raise argparse.ArgumentTypeError(f"--workers {text!r}: expected a whole number ≥ 0")
    return n


def _loss_spec(text: str):
    """Parse START:STOP:COUNT into a list of probabilities."""
    import numpy as np
    parts = text.split(":")
    try:
        if len(parts) == 1:
            vals = [float(parts[0])]
        elif len(parts) == 3:
            a, b, n = float(parts[0]), float(parts[1]), int(parts[2])
            if n < 1:
                raise ValueError
            vals = list(np.linspace(a, b, n))
        else:
            raise ValueError
    except ValueError:
        raise argparse.ArgumentTypeError(f"--loss {text!r}: expected START:STOP:COUNT, e.g. 0:1:21") from None
    if any(not (0.0 <= v <= 1.0) or not math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"--loss {text!r}: probabilities must lie in [0, 1]")
    return [float(v) for v in vals]


def _seed(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = -1
    if not 0 <= n < 2 ** 63:
        raise argparse.ArgumentTypeError(f"--seed {text!r}: expected a whole number ≥ 0")
    return n


def _count(text: str) -> int:
    try:
        n = int(float(text)) if text.strip().lower() not in ("nan", "inf", "-inf") else -1
    except (ValueError, OverflowError):
        n = -1
    if n < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a whole number ≥ 1")
    return n


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return v


def _one_line(message: str) -> str:
    """The message on one line: newlines become spaces, other control and line-breaking characters
    (``\\r``, ``\\x0b``, ``\\x85``, ``\\u2028`` ... from a key or value in the input) are escaped."""
    message = str(message).replace("\n", " ")
    if message.isprintable():
        return message
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in message)


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        sys.stderr.write(f"meshflight: error: {_one_line(message)}\n")
        sys.exit(EXIT_USAGE)


def _topo_arg(sp) -> None:
    """TOPO, --set and --max-blocks: the arguments of every command that reads a topology."""
    sp.add_argument("topology", metavar="TOPO",
                    help="topology file (.toml, .ssp or .ssd) or a shipped name such as thesis/ch2_predecessor "
                         "(`meshflight topologies` lists them)")
    sp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a topology value, e.g. vehicle.tau=0.2 or controller.num=[3,1]")
    sp.add_argument("--max-blocks", type=_count, metavar="N",
                    help="allow diagrams of up to N blocks (default 20000; see docs/topology.md, Limits)")


def _add_setup_commands(sub) -> None:
    """demo, check, topologies, init."""
    s = sub.add_parser(
        "demo", help="the thesis' Chapter 6 study: nine helicopters, mesh stability, packet losses, H∞ curve",
        description="Formation flight of nine Yamaha R-50 helicopters in a 3×3 mesh (thesis Chapter 6): mesh "
                    "stability of predecessor following (Fig 6.5), time responses (Figs 6.6, 6.7), a co-simulation "
                    "with lost leader packets logged to MCAP, the packet-loss MJLS of the whole formation and its "
                    "H∞ curve against the loss probability (Fig 6.9). Writes report.html/.md/.json, figures and "
                    "lossy_run.mcap into --out; a few minutes (--quick: about one). Progress on "
                    "stderr; the summary on stdout.")
    s.add_argument("--out", default="out/demo", metavar="DIR",
                   help="folder of the report, figures and log (default out/demo; replaced only on success)")
    s.add_argument("--quick", action="store_true", help="11 loss probabilities instead of 21 (a smoke run)")

    s = sub.add_parser("check", help="validate a topology and print its graph")
    _topo_arg(s)
    s.add_argument("--json", action="store_true", help="print the graph as JSON")
    s.add_argument("--draw", metavar="GRAPH.svg", help="draw the blocks and connections to an .svg or .png file")
    from meshflight.master_cmd import add_arguments as _master_arguments
    _master_arguments(s)

    s = sub.add_parser("topologies", help="list the shipped topologies (names every TOPO accepts)")
    s.add_argument("--json", action="store_true", help="print the list as JSON")

    s = sub.add_parser("init", help="copy a shipped topology into the working folder to edit")
    s.add_argument("name", help="name of the new topology (written to NAME.toml; never overwritten)")
    s.add_argument("--from", dest="source", required=True, metavar="TOPO",
                   help="shipped name (e.g. thesis/ch2_predecessor) or path of the topology to copy")


def _add_analysis_commands(sub) -> None:
    """run, analyze, trim, requirements."""
    s = sub.add_parser("run", help="co-simulate a topology")
    _topo_arg(s)
    s.add_argument("--t-final", type=_positive, help="final time in seconds (default: the topology's)")
    s.add_argument("--seed", type=_seed, default=0, help="seed of the packet-loss generator (default 0)")
    s.add_argument("--max-steps", type=_count, metavar="N",
                   help="allow runs of up to N communication steps (default 50000000)")
    s.add_argument("--log", metavar="F.mcap", help="write every signal to an MCAP log")
    s.add_argument("--plot", metavar="DIR", help="write PNG plots of spacing errors and controls")
    s.add_argument("--method", choices=["auto", "exact", "blockwise"], default="auto",
                   help="how continuous blocks are advanced (default auto)")
    s.add_argument("--json", action="store_true", help="print a JSON summary")
    s.add_argument("--runs", type=_count, metavar="R",
                   help="a Monte Carlo ensemble of R loss realizations, stepped as one batched run")
    s.add_argument("--scheduler", metavar="ADDRESS", help="with --runs: step the runs on this Dask scheduler")

    s = sub.add_parser("analyze", help="string/mesh stability and packet-loss (MJLS) analysis")
    _topo_arg(s)
    s.add_argument("--loss", type=_loss_spec, metavar="START:STOP:COUNT",
                   help="sweep the loss probability of the Bernoulli channels")
    s.add_argument("--channel", help="sweep only this channel")
    s.add_argument("--method", choices=["auto", "lmi", "riccati"], default="auto", help="H-infinity method")
    s.add_argument("--report", metavar="DIR", help="write an HTML/Markdown report with figures")
    s.add_argument("--json", action="store_true", help="print the numbers as JSON")
    s.add_argument("--nonlinear-check", action="store_true",
                   help="R-50 formations: where the hover analysis holds against the rigid-body model (issue 16)")
    s.add_argument("--monte-carlo", type=_count, metavar="R",
                   help="check the MJLS mean and second moment of every output against R co-simulations")
    s.add_argument("--seed", type=_seed, default=0, help="seed of the --monte-carlo ensemble (default 0)")
    s.add_argument("--scheduler", metavar="ADDRESS",
                   help="run the loss sweep and the --monte-carlo ensemble on this Dask scheduler")

    s = sub.add_parser("trim", help="operating point of a diagram: hover, straight flight or a coordinated turn")
    _topo_arg(s)
    from meshflight.trim_cmd import add_arguments as _trim_arguments
    _trim_arguments(s)

    s = sub.add_parser("requirements", help="largest loss rate per sample time / bit rate that keeps an H∞ budget",
                       description="For each sample time, the largest packet-loss probability p_max with "
                                   "γ(p, T) ≤ K·γ(0, T), every step of the search a certified budget test "
                                   "(docs/tutorial.md, 'How reliable must my network be?').")
    _topo_arg(s)
    from meshflight.requirements_cmd import add_arguments as _req_arguments
    _req_arguments(s)


def _add_output_commands(sub) -> None:
    """synthesize, export-fmu, export-ssp, reproduce."""
    s = sub.add_parser("synthesize", help="mode-dependent H-infinity synthesis (Theorem 5.4)")
    _topo_arg(s)
    s.add_argument("--loss", type=_loss_spec, metavar="START:STOP:COUNT", help="loss probabilities")
    s.add_argument("--report", metavar="DIR",
                   help="write an HTML/Markdown report: γ(p)/γ(0), every point, the controller as matrices "
                        "(and controller.npz / controller.json)")
    s.add_argument("-o", "--output", metavar="CONTROLLER.toml", help="write the controller (largest p) as a topology")
    s.add_argument("--workers", type=_workers, default=1, metavar="N",
                   help="solve the loss probabilities in N local processes (0: one per core; default 1, "
                        "which warm-starts each point from the previous one)")
    s.add_argument("--time-limit", type=_seconds, metavar="S",
                   help="give up on a loss probability after S seconds (status numerical_trouble)")
    s.add_argument("--json", action="store_true", help="print the numbers as JSON")

    s = sub.add_parser("export-fmu", help="export a block as an FMU")
    _topo_arg(s)
    s.add_argument("block", help="name of the block to export")
    s.add_argument("-o", "--output", required=True, metavar="F.fmu", help="the FMU file to write")
    s.add_argument("--fmi-version", type=int, choices=[2, 3], default=3, help="FMI standard version (default 3)")
    s.add_argument("--interface", choices=["me", "cs"], default="me",
                   help="model exchange (me: the importer integrates) or co-simulation (cs: the FMU steps "
                        "itself at the topology's sample_time); default me")

    s = sub.add_parser("export-ssp", help="export a topology and its FMUs as an SSP archive")
    _topo_arg(s)
    s.add_argument("-o", "--output", required=True, metavar="F.ssp", help="the SSP archive to write")

    s = sub.add_parser("reproduce", help="compute the thesis targets (table and figures into --out DIR)")
    s.add_argument("--only", nargs="+", metavar="ID", help="only these target ids (e.g. 2.1 6.4); writes no file")
    s.add_argument("--json", action="store_true",
                   help="print the rows (sentence, value, thesis value, unit, tolerance, ok) as JSON; writes no file")
    s.add_argument("--out", metavar="DIR", default=None,
                   help="folder of reproduction.md and figures/ (default out/reproduce)")
    s.add_argument("--docs", action="store_true",
                   help="regenerate docs/reproduction.md and docs/figures of the development checkout")
    s.add_argument("--output", default=None, metavar="FILE.md",
                   help="Markdown file to write instead (figures/ beside it)")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="meshflight", description="Co-simulation and MJLS analysis of vehicle formations.")
    from meshflight import __version__
    p.add_argument("--version", action="version", version=f"meshflight {__version__}")
    p.add_argument("-q", "--quiet", action="store_true",
                   help="no progress on stderr (also MESHFLIGHT_PROGRESS=0); errors are still printed")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    for add in (_add_setup_commands, _add_analysis_commands, _add_output_commands):
        add(sub)
    for sp in sub.choices.values():     # --quiet after the command name too (meshflight analyze T --quiet)
        sp.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                        help="no progress on stderr (also MESHFLIGHT_PROGRESS=0)")
    return p
