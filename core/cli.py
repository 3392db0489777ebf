"""The ``meshflight`` command line.

Every error a user can cause prints one line on stderr and exits with 2;
``--json`` prints one JSON document on stdout and nothing else there.
"""
from __future__ import annotations

import json
import os
import sys
import traceback

from meshflight.cli_parser import EXIT_USAGE, _one_line, build_parser  # noqa: F401  (re-exported)
from meshflight.errors import MeshflightError


def _load(args):
    from meshflight import load  # the face's load: SSP and FMU support registered
    from meshflight.topologies import parse_overrides
    d = load(args.topology, overrides=parse_overrides(args.set))
    if args.command in ("run", "analyze", "synthesize", "requirements"):   # long commands: the heartbeat names them from here on
        from meshflight.solvers.progress import active
        shown = active()
        if shown is not None:
            shown(args.command, 0, 0, d.name)
    return d


def cmd_check(args) -> int:
    if getattr(args, "draw", None):
        from meshflight.graph_draw import check_draw_path
        check_draw_path(args.draw)
    d = _load(args)
    if getattr(args, "master", None):
        from meshflight.master_cmd import master_check
        return master_check(d, args)
    if getattr(args, "draw", None):
        from meshflight.graph_draw import draw_graph
        draw_graph(d, args.draw)
    if args.json:
        doc = {"name": d.name, "sample_time": d.sample_time, "t_final": d.t_final,
               "blocks": [{"name": n, "type": b.type_name, "continuous_states": b.n_cont,
                           "discrete_states": b.n_disc} for n, b in d.blocks.items()],
               "connections": [{"from": ".".join(s), "to": ".".join(t)} for t, s in d.connections.items()]}
        print(json.dumps(doc))
    else:
        print(d.describe())
        if getattr(args, "draw", None):
            print(f"graph: {args.draw}")
        print("ok")
    return 0


def cmd_topologies(args) -> int:
    from meshflight.topologies_cmd import topologies_command
    return topologies_command(args)


def cmd_init(args) -> int:
    from meshflight.topologies_cmd import init_command
    return init_command(args)


def cmd_run(args) -> int:
    from meshflight.solvers.cosim import simulate
    from meshflight.plots import plot_run
    from meshflight.report import StagedDir
    from meshflight.solvers.mcaplog import check_log_path
    # output paths are checked before any work starts, so a bad one costs nothing and writes nothing
    if args.log:
        check_log_path(args.log)
    if args.plot:
        check_output_dir(args.plot)
    if getattr(args, "runs", None):
        if args.plot:
            raise MeshflightError("--plot draws one run; with --runs, plot a run alone (run r has seed "
                                  "meshflight.solvers.ensemble.run_seed(seed, r)) or log the ensemble with --log")
        from meshflight.monte_carlo import run_command
        return run_command(_load(args), args)
    elif getattr(args, "scheduler", None):
        raise MeshflightError("--scheduler steps an ensemble: give --runs R")
    d = _load(args)
    r = simulate(d, args.t_final, seed=args.seed, log=args.log, method=args.method)
    plots = []
    try:
        if args.plot:
            with StagedDir(args.plot) as tmp:
                names = [os.path.basename(p) for p in plot_run(r, tmp)]
            plots = [os.path.join(args.plot, n) for n in names]
        followers = r.followers()
    except BaseException:  # a failed run leaves nothing behind, not even the finished log
        if args.log and os.path.isfile(args.log):
            os.unlink(args.log)
        raise
    if args.json:
        doc = {"t_final": float(r.time[-1]), "steps": r.steps, "followers": followers}
        if r.modes:
            doc["channels"] = {c: {"received": int((th % 2 == 1).sum()), "steps": int(th.size)}
                               for c, th in r.modes.items()}
        print(json.dumps(doc))
    else:
        print(f"{d.name}: {r.steps} steps to t = {r.time[-1]:g} s ({r.meta['method']} method)")
        for f in followers:
            print(f"  {f['name']:>8}: peak spacing error {f['peak_spacing_error']:.4g}, "
                  f"peak control {f['peak_control']:.4g}")
        if r.modes:
            from meshflight.run_summary import channel_lines, channel_statistics
            print("\n".join(channel_lines(channel_statistics(d, r))))
        if args.log:
            print(f"log: {args.log}")
        for p in plots:
            print(f"plot: {p}")
    return 0


def cmd_analyze(args) -> int:
    from meshflight.analysis import analyze_command
    if args.report:
        check_output_dir(args.report)
    return analyze_command(_load(args), args)


def cmd_trim(args) -> int:
    from meshflight.trim_cmd import trim_command
    return trim_command(_load(args), args)


def cmd_synthesize(args) -> int:
    from meshflight.synthesize_cmd import synthesize_command
    if args.report:
        check_output_dir(args.report)
    if args.output:
        check_output_file(args.output)
    return synthesize_command(_load(args), args)


def cmd_demo(args) -> int:
    from meshflight.demo import demo
    return demo(args)


def cmd_reproduce(args) -> int:
    from meshflight.reproduce import reproduce_command
    return reproduce_command(args)


def cmd_export_fmu(args) -> int:
    from meshflight.export_cmd import export_fmu_command
    check_output_file(args.output)
    return export_fmu_command(args)


def cmd_export_ssp(args) -> int:
    from meshflight.export_cmd import export_ssp_command
    check_output_file(args.output)
    return export_ssp_command(args)


COMMANDS = {"check": cmd_check, "run": cmd_run, "analyze": cmd_analyze, "synthesize": cmd_synthesize,
            "demo": cmd_demo, "reproduce": cmd_reproduce, "export-fmu": cmd_export_fmu,
            "export-ssp": cmd_export_ssp, "topologies": cmd_topologies, "init": cmd_init}

COMMANDS["trim"] = cmd_trim


def cmd_requirements(args) -> int:
    from meshflight.requirements_cmd import requirements_command
    if args.report:
        check_output_dir(args.report)
    return requirements_command(_load(args), args)


COMMANDS["requirements"] = cmd_requirements


def check_output_dir(path: str) -> str:
    """An output folder (``--plot``, ``--report``): refuse an existing file or an unwritable place up front."""
    if os.path.exists(path) and not os.path.isdir(path):
        raise MeshflightError("output folder is an existing file", file=path)
    probe = os.path.abspath(path)
    while not os.path.exists(probe):
        probe = os.path.dirname(probe)
    if not os.path.isdir(probe):
        raise MeshflightError(f"cannot create the output folder: {probe!r} is a file", file=path)
    if not os.access(probe, os.W_OK | os.X_OK):
        raise MeshflightError(f"cannot create the output folder: {probe!r} is not writable", file=path)
    return path


def check_output_file(path: str) -> str:
    """An output file (``-o``): refuse a folder or a place that cannot be written, before any work."""
    if os.path.isdir(path):
        raise MeshflightError("output path is a folder; give a file name", file=path)
    check_output_dir(os.path.dirname(os.path.abspath(path)))
    return path


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised like SIGINT so runs finalize their logs and remove staging folders."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _on_signal(signum, frame):
    raise Terminated(signum)


def _install_signal_handlers() -> dict:
    """Route SIGTERM and SIGHUP through :class:`Terminated`; return the handlers to restore."""
    import signal
    old = {}
    for name in ("SIGTERM", "SIGHUP"):
        sig = getattr(signal, name, None)
        if sig is not None:
            try:
                old[sig] = signal.signal(sig, _on_signal)
            except (ValueError, OSError):  # not the main thread: leave the default
                pass
    return old


def _apply_limits(args) -> None:
    from meshflight.components.limits import set_limits
    set_limits(max_blocks=getattr(args, "max_blocks", None), max_steps=getattr(args, "max_steps", None))


def _resolve_topology(args) -> None:
    """A TOPO argument may be a path or a shipped name (``thesis/ch2_predecessor``): an existing path wins."""
    if isinstance(getattr(args, "topology", None), str):
        from meshflight.topologies import resolve
        args.topology = resolve(args.topology)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``meshflight`` command."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:  # a usage error (one line, printed by _Parser.error), --help or --version
        return e.code if isinstance(e.code, int) else EXIT_USAGE
    handlers = _install_signal_handlers()
    from meshflight.components.limits import limits, set_limits
    saved = limits()
    try:
        _apply_limits(args)
        _resolve_topology(args)
        from meshflight.progress import command_progress
        with command_progress(args):
            rc = COMMANDS[args.command](args)
    except MeshflightError as e:
        msg = _one_line(str(e))
        sys.stderr.write(f"meshflight: error: {msg}\n")
        return EXIT_USAGE
    except Terminated as e:
        import signal
        sys.stderr.write(f"meshflight: terminated by {signal.Signals(e.signum).name}\n")
        return 128 + e.signum
    except KeyboardInterrupt:
        sys.stderr.write("meshflight: interrupted\n")
        return 130
    except MemoryError:
        sys.stderr.write("meshflight: error: out of memory (the problem is too large for this machine; see the "
                         "limits in docs/topology.md)\n")
        return EXIT_USAGE
    except RecursionError:
        sys.stderr.write("meshflight: error: input nested too deeply\n")
        return EXIT_USAGE
    except BrokenPipeError:
        return 0
    except Exception as e:  # an internal error: say so on one line, keep the trace for debugging
        if os.environ.get("MESHFLIGHT_DEBUG"):
            traceback.print_exc()
        first = _one_line(str(e).splitlines()[0]) if str(e).strip() else ""
        sys.stderr.write(f"meshflight: internal error: {type(e).__name__}: {first}"
                         " (set MESHFLIGHT_DEBUG=1 for the traceback)\n")
        return 1
    finally:
        set_limits(**vars(saved))
        import signal
        for sig, h in handlers.items():
            signal.signal(sig, h)
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
