"""MCAP logs of co-simulations: one topic per signal, JSON messages with a JSON schema.

Every signal ``"block.port"`` is its own topic; each message is
``{"t": seconds, "value": [numbers]}`` so Foxglove can plot ``value[0]``.
Channel modes are topics ``"<channel>.theta"`` with ``{"t", "value": [θ]}``.
The log is written unchunked and flushed every step to ``<log>.partial``
and moved to ``<log>`` when the run ends: on success, or on an interrupt
(SIGINT, SIGTERM, SIGHUP), after writing the footer.  A run that fails with an
error removes it, so a failed run leaves nothing behind (issue 18); a run
killed outright (SIGKILL) leaves ``<log>.partial``, which :func:`read_log`
reads up to its last complete step.
Floats are written with ``repr`` precision, so values round-trip exactly.
"""
from __future__ import annotations

import contextlib
import json
import signal
import threading
import os

import numpy as np
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.records import Channel, Message, Schema, Metadata
from mcap.writer import Writer

from meshflight.components.errors import MeshflightError

SCHEMA = {
    "type": "object",
    "title": "meshflight.Signal",
    "properties": {
        "t": {"type": "number", "description": "simulation time (s)"},
        "value": {"type": "array", "items": {"type": "number"}, "description": "signal value"},
    },
    "required": ["t", "value"],
}


PARTIAL = ".partial"


def check_log_path(path) -> str:
    """Validate an output log path before any work starts; return it as a string.

    Raises
    ------
    MeshflightError
        If the path is not text, is a directory, or its folder cannot be created or written.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise MeshflightError(f"log path must be a string or path, got {type(path).__name__}")
    path = os.fspath(path)
    if not isinstance(path, str) or not path or "\0" in path:
        raise MeshflightError(f"log path {path!r} is not a valid file name")
    if os.path.isdir(path):
        raise MeshflightError("the log path is a directory; give a file name such as run.mcap", file=path)
    parent = os.path.dirname(os.path.abspath(path))
    probe = parent
    while not os.path.exists(probe):
        probe = os.path.dirname(probe)
    if not os.path.isdir(probe):
        raise MeshflightError(f"cannot write the log: {probe!r} is a file, not a folder", file=path)
    if not os.access(probe, os.W_OK | os.X_OK):
        raise MeshflightError(f"cannot write the log: folder {probe!r} is not writable", file=path)
    return path


_DEFERRED = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, n))


@contextlib.contextmanager
def _signals_deferred():
    """Hold SIGINT/SIGTERM/SIGHUP while a step or the footer is written.

    A KeyboardInterrupt raised inside a buffered write left the file object
    unusable, and the footer written after it failed with "I/O operation on
    closed file" (seen once in CI on the SIGINT test).  Blocked signals are
    delivered when the mask is restored, between two steps.
    """
    if not _DEFERRED or not hasattr(signal, "pthread_sigmask") or \
            threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, _DEFERRED)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


class LogWriter:
    """Incremental MCAP writer used by :func:`meshflight.solvers.cosim.simulate`.

    Writes ``path + ".partial"``; :meth:`commit` finishes the file and moves it to ``path``,
    :meth:`abort` removes it.
    """

    def __init__(self, path: str, names: list[str], units: dict[str, str], channels: list[str], meta: dict):
        path = check_log_path(path)
        d = os.path.dirname(os.path.abspath(path))
        try:
            os.makedirs(d, exist_ok=True)
            self.fh = open(path + PARTIAL, "wb")
        except OSError as e:
            raise MeshflightError(f"cannot write the log: {e.strerror or e}", file=path) from None
        self.path, self.partial = path, path + PARTIAL
        self.w = Writer(self.fh, use_chunking=False)
        self.w.start(profile="", library="meshflight")
        schema_id = self.w.register_schema("meshflight.Signal", "jsonschema", json.dumps(SCHEMA).encode())
        self.w.add_metadata("meshflight", {"meta": json.dumps(meta, default=str),
                                           "signals": json.dumps(names), "channels": json.dumps(channels)})
        self.ids, self.sizes = [], []
        for n in names:
            self.ids.append(self.w.register_channel(n, "json", schema_id, {"unit": units.get(n, "")}))
        self.theta_ids = [self.w.register_channel(f"{c}.theta", "json", schema_id, {"unit": "1"}) for c in channels]
        self.names = names
        self._sizes = None
        self.seq = 0
        self.fh.flush()

    def set_sizes(self, sizes: list[int]) -> None:
        self._sizes = sizes

    def write_step(self, t: float, values: np.ndarray, theta: np.ndarray) -> None:
        with _signals_deferred():
            self._write_step(t, values, theta)

    def _write_step(self, t: float, values: np.ndarray, theta: np.ndarray) -> None:
        ns = int(round(t * 1e9))
        vals = values.tolist()
        if self._sizes is None:
            self._sizes = [1] * len(self.names)
        j = 0
        for cid, size in zip(self.ids, self._sizes):
            msg = '{"t": %r, "value": %s}' % (t, json.dumps(vals[j:j + size]))
            self.w.add_message(cid, log_time=ns, data=msg.encode(), publish_time=ns, sequence=self.seq)
            j += size
        for cid, th in zip(self.theta_ids, theta.tolist()):
            self.w.add_message(cid, log_time=ns, data=('{"t": %r, "value": [%d]}' % (t, th)).encode(),
                               publish_time=ns, sequence=self.seq)
        self.seq += 1
        self.fh.flush()

    def close(self) -> None:
        if self.fh.closed:
            return
        with _signals_deferred():
            try:
                self.w.finish()
            finally:
                self.fh.close()

    def commit(self) -> None:
        """Write the footer and move the log into place."""
        self.close()
        try:
            os.replace(self.partial, self.path)
        except OSError as e:
            raise MeshflightError(f"cannot move the finished log into place: {e.strerror or e}", file=self.path) from None

    def abort(self) -> None:
        """Close and remove the log: a failed run leaves no output behind."""
        try:
            self.fh.close()
        finally:
            try:
                os.unlink(self.partial)
            except FileNotFoundError:
                pass


def write_ensemble_log(path: str, res, runs=(0,)) -> None:
    """Write an ensemble (:class:`~meshflight.solvers.ensemble.EnsembleResult`) to an MCAP log.

    Topics ``mean/<signal>`` and ``std/<signal>`` (the ensemble statistics at each
    step, std with ddof = 1) and, for each run r in ``runs``, ``run<r>/<signal>``
    and ``run<r>/<channel>.theta``.  :func:`read_log` reads it back with these names.
    """
    runs = list(runs)
    names = [f"{s}/{n}" for s in ("mean", "std") for n in res.names] + \
            [f"run{r}/{n}" for r in runs for n in res.names]
    units = {f"{s}/{n}": res.units.get(n, "") for s in ["mean", "std"] + [f"run{r}" for r in runs] for n in res.names}
    chans = [f"run{r}/{c}" for r in runs for c in res.channels]
    meta = {**res.meta, "logged_runs": runs, "seeds_logged": [res.seeds[r] for r in runs]}
    w = LogWriter(path, names, units, chans, meta)
    w.set_sizes(list(res.sizes) * (2 + len(runs)))
    R = res.runs
    mean = res.records.mean(axis=2)
    std = res.records.std(axis=2, ddof=1) if R > 1 else np.zeros_like(mean)
    try:
        for k, t in enumerate(res.time):
            vals = np.concatenate([mean[k], std[k]] + [res.records[k, :, r] for r in runs])
            th = np.concatenate([res.modes[k, :, r] for r in runs]) if chans else np.zeros(0, int)
            w.write_step(float(t), vals, th.astype(int))
    except BaseException:
        w.abort()
        raise
    w.commit()


def read_log(path: str):
    """Read an MCAP log written by meshflight back into a :class:`SimulationResult`.

    A log cut short (a run killed half-way) is read up to its last complete step.

    Parameters
    ----------
    path : str
        The ``.mcap`` file.

    Returns
    -------
    SimulationResult

    Raises
    ------
    MeshflightError
        If the file is missing or not a meshflight MCAP log.
    """
    from .simulation_result import SimulationResult
    if not os.path.exists(path):
        raise MeshflightError("no such log file", file=path)
    channels: dict[int, str] = {}
    units: dict[str, str] = {}
    data: dict[str, list] = {}
    times: dict[str, list] = {}
    meta: dict = {}
    names: list[str] = []
    chans: list[str] = []
    with open(path, "rb") as fh:
        try:
            for rec in StreamReader(fh, skip_magic=False).records:
                if isinstance(rec, Channel):
                    channels[rec.id] = rec.topic
                    units[rec.topic] = rec.metadata.get("unit", "")
                    data.setdefault(rec.topic, [])
                    times.setdefault(rec.topic, [])
                elif isinstance(rec, Metadata) and rec.name == "meshflight":
                    meta = json.loads(rec.metadata.get("meta", "{}"))
                    names = json.loads(rec.metadata.get("signals", "[]"))
                    chans = json.loads(rec.metadata.get("channels", "[]"))
                elif isinstance(rec, Message):
                    topic = channels.get(rec.channel_id)
                    if topic is None:
                        continue
                    m = json.loads(rec.data)
                    data[topic].append(m["value"])
                    times[topic].append(m["t"])
        except Exception as e:  # a truncated tail: keep what was complete
            if not channels:
                raise MeshflightError(f"not a readable MCAP log ({type(e).__name__}: {e})", file=path) from None
    if not channels:
        raise MeshflightError("not a meshflight MCAP log (no channels)", file=path)
    topics = names or [t for t in data if not t.endswith(".theta")]
    # complete steps only: every topic must have the step
    n = min((len(data[t]) for t in list(data)), default=0)
    time = np.array(times[topics[0]][:n]) if topics else np.zeros(0)
    signals = {}
    for tname in topics:
        arr = np.array(data[tname][:n], float)
        signals[tname] = arr[:, 0] if arr.ndim == 2 and arr.shape[1] == 1 else arr
    modes = {c: np.array(data[f"{c}.theta"][:n], int).reshape(-1) for c in chans if f"{c}.theta" in data}
    return SimulationResult(time, signals, modes, {t: units.get(t, "") for t in topics}, meta)
