"""Record any Crazyflie log variables from the TOC to a CSV file (``flightctl logs record``).

Planning is pure (:func:`plan_blocks`): the requested variables are packed first-fit
decreasing into log blocks within the firmware limits (``LOG_MAX_LEN`` 26 data bytes per
block, ``LOG_MAX_BLOCKS`` 16 blocks, ``LOG_MAX_OPS`` 128 variables) and the rate must be a
whole number of 10 ms periods (cflib's START packet carries the period in 10 ms units), 1..100 Hz.

:func:`record` connects (``flightctl.link.session.open_crazyflie``: deadline on the connect,
plus bounded retries here), starts the blocks, writes one CSV row per received log packet as it
arrives (flushed at least every 0.1 s, so a crash loses at most that), and on the duration or
Ctrl-C stops and deletes the blocks and closes the link. Dropped samples are counted from gaps
in the firmware's 24-bit millisecond timestamp (unwrapped; it wraps every ~4.66 h). Losses
before a block's first or after its last received packet leave no gap; ``expected`` (from the
host's recording time) shows those.

Values are stored exactly as the firmware reports them (raw firmware variables in their TOC
type; no unit conversion); timestamps are in seconds.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import difflib
import json
import math
import queue
import signal
import sys
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any

from flightctl.link.crazyflie import LinkError

LOG_MAX_LEN = 26
LOG_MAX_BLOCKS = 16
LOG_MAX_OPS = 128
PERIOD_UNIT_MS = 10
MIN_HZ, MAX_HZ = 1.0, 100.0
RATE_TOLERANCE = 0.01        # a requested rate within 1 % of 100/k Hz is accepted as k * 10 ms
TIMESTAMP_BITS = 24
FLUSH_INTERVAL_S = 0.05      # the bound is 0.1 s
START_TIMEOUT_S = 3.0
STOP_TIMEOUT_S = 1.0
FORMAT_NAME = "flightctl-logrecord"
FORMAT_VERSION = 1

TYPE_SIZES: dict[str, int] = {
    "uint8_t": 1, "int8_t": 1, "uint16_t": 2, "int16_t": 2, "FP16": 2,
    "uint32_t": 4, "int32_t": 4, "float": 4,
}
"""Byte size of each cflib log TOC type (``LogTocElement.types``)."""

UNITS_NOTE = ("values are raw firmware log variables exactly as reported, in their TOC type "
              "(no unit conversion); t_fw_s: firmware timestamp [s] (24-bit ms counter, "
              "unwrapped); t_host_s: host monotonic time [s] since start_utc; block: index into "
              "blocks; a variable's column is empty in rows of the other blocks")


class LogPlanError(ValueError):
    """The requested variables or rate cannot be logged; the message says why and what to do."""


# ---- planning (pure) -------------------------------------------------------------------------
@dataclass(frozen=True)
class LogVar:
    """One TOC variable: ``group.name`` and its cflib type string."""

    name: str
    ctype: str

    @property
    def size(self) -> int:
        return TYPE_SIZES[self.ctype]


@dataclass(frozen=True)
class BlockPlan:
    """One log block: its variables (packing order) and period."""

    index: int
    variables: tuple[LogVar, ...]
    period_ms: int

    @property
    def size(self) -> int:
        return sum(v.size for v in self.variables)

    @property
    def names(self) -> list[str]:
        return [v.name for v in self.variables]

    def to_dict(self) -> dict[str, Any]:
        return {"block": self.index, "vars": self.names, "bytes": self.size,
                "period_ms": self.period_ms}


def period_ms_for(hz: float) -> int:
    """The log period [ms] for ``hz``: a whole number of 10 ms units, or ``LogPlanError``."""
    if not math.isfinite(hz) or not MIN_HZ <= hz <= MAX_HZ:
        raise LogPlanError(f"--hz {hz:g} is outside {MIN_HZ:g}..{MAX_HZ:g} Hz (the firmware "
                           "period is a whole number of 10 ms units, from 10 ms)")
    units = max(1, round(1000.0 / (hz * PERIOD_UNIT_MS)))
    actual = 1000.0 / (units * PERIOD_UNIT_MS)
    if abs(actual - hz) > RATE_TOLERANCE * hz:
        exact = 1000.0 / (hz * PERIOD_UNIT_MS)
        near = sorted({f"{1000.0 / (k * PERIOD_UNIT_MS):.4g}"
                       for k in (math.floor(exact), math.ceil(exact)) if k >= 1}, key=float)
        raise LogPlanError(f"--hz {hz:g} is not a whole number of 10 ms periods (100/k Hz); "
                           f"nearest: {', '.join(near)} Hz")
    return units * PERIOD_UNIT_MS


def _unknown_message(name: str, known: Sequence[str]) -> str:
    close = difflib.get_close_matches(name, known, n=3, cutoff=0.7)
    if not close:  # a right name in the wrong group, or a group typo
        short = name.rpartition(".")[2]
        close = [k for k in known if k.rpartition(".")[2] == short][:3]
    hint = f"; did you mean {', '.join(close)}?" if close else ""
    return f"{name!r} is not in the log TOC{hint}"


def resolve_vars(names: Sequence[str], toc_types: Mapping[str, str]) -> list[LogVar]:
    """``names`` as ``LogVar`` with their TOC types; ``LogPlanError`` names every unknown,
    duplicate or badly typed one."""
    if not names:
        raise LogPlanError("no log variables given (--vars GROUP.NAME,...)")
    known = sorted(toc_types)
    problems = [_unknown_message(n, known) for n in names if n not in toc_types]
    seen: set[str] = set()
    for n in names:
        if n in seen:
            problems.append(f"{n!r} is listed twice")
        seen.add(n)
    problems += [f"{n!r} has TOC type {toc_types[n]!r}, not a log type"
                 for n in names if n in toc_types and toc_types[n] not in TYPE_SIZES]
    if problems:
        raise LogPlanError("; ".join(dict.fromkeys(problems)))
    return [LogVar(n, toc_types[n]) for n in names]


def pack_first_fit_decreasing(variables: Sequence[LogVar],
                              capacity: int = LOG_MAX_LEN) -> list[list[LogVar]]:
    """Bins of at most ``capacity`` bytes: largest first, each into the first bin it fits
    (stable: equal sizes keep the given order)."""
    bins: list[list[LogVar]] = []
    used: list[int] = []
    for var in sorted(variables, key=lambda v: -v.size):
        for i, fill in enumerate(used):
            if fill + var.size <= capacity:
                bins[i].append(var)
                used[i] += var.size
                break
        else:
            bins.append([var])
            used.append(var.size)
    return bins


def plan_blocks(names: Sequence[str], toc_types: Mapping[str, str],
                hz: float) -> list[BlockPlan]:
    """Pack ``names`` (``group.name``; ``toc_types`` maps each TOC name to its cflib type, e.g.
    ``"float"``) into log blocks of <= 26 bytes at ``hz``. Raises ``LogPlanError`` for an
    unknown name (with close TOC names), > 128 variables, > 16 blocks or a bad rate."""
    period_ms = period_ms_for(hz)
    variables = resolve_vars(names, toc_types)
    if len(variables) > LOG_MAX_OPS:
        raise LogPlanError(f"{len(variables)} variables requested; the firmware logs at most "
                           f"{LOG_MAX_OPS} (LOG_MAX_OPS)")
    bins = pack_first_fit_decreasing(variables)
    if len(bins) > LOG_MAX_BLOCKS:
        total = sum(v.size for v in variables)
        raise LogPlanError(f"{len(variables)} variables ({total} bytes) need {len(bins)} log "
                           f"blocks of {LOG_MAX_LEN} bytes; the firmware has at most "
                           f"{LOG_MAX_BLOCKS} (LOG_MAX_BLOCKS)")
    return [BlockPlan(i, tuple(b), period_ms) for i, b in enumerate(bins)]


# ---- timestamps and drops (pure) -------------------------------------------------------------
class TimestampUnwrapper:
    """Turns the firmware's wrapping 24-bit ms counter into a monotonic ms count. A step
    backwards of less than half the range is taken as a late packet, not a wrap."""

    def __init__(self, bits: int = TIMESTAMP_BITS) -> None:
        self._modulus = 1 << bits
        self._last_raw: int | None = None
        self._last = 0

    def __call__(self, raw: int) -> int:
        if self._last_raw is None:
            self._last_raw, self._last = raw, raw
            return raw
        step = (raw - self._last_raw) % self._modulus
        if step >= self._modulus // 2:
            return self._last + step - self._modulus
        self._last_raw, self._last = raw, self._last + step
        return self._last


def missing_between(prev_ms: int, now_ms: int, period_ms: int) -> int:
    """Samples missing between two received ones ``period_ms`` apart (rounded: tick jitter)."""
    if now_ms <= prev_ms:
        return 0
    return max(0, round((now_ms - prev_ms) / period_ms) - 1)


@dataclass
class BlockCounter:
    """Received and dropped samples of one block, fed with unwrapped timestamps."""

    period_ms: int
    received: int = 0
    dropped: int = 0
    late: int = 0
    last_ms: int | None = None

    def add(self, t_ms: int) -> None:
        self.received += 1
        if self.last_ms is not None and t_ms <= self.last_ms:
            self.late += 1
            return
        if self.last_ms is not None:
            self.dropped += missing_between(self.last_ms, t_ms, self.period_ms)
        self.last_ms = t_ms


def count_dropped(raw_timestamps: Sequence[int], period_ms: int) -> int:
    """Dropped samples in one block's sequence of raw 24-bit timestamps."""
    unwrap, counter = TimestampUnwrapper(), BlockCounter(period_ms)
    for raw in raw_timestamps:
        counter.add(unwrap(raw))
    return counter.dropped


# ---- report ----------------------------------------------------------------------------------
@dataclass
class BlockReport:
    """Per block: expected (nominal rate x the host time it ran) vs received, and drops."""

    block: int
    log_id: int
    variables: list[str]
    bytes: int
    period_ms: int
    expected: int
    received: int
    dropped: int
    late: int


@dataclass
class RecordReport:
    """What :func:`record` wrote and how complete it is."""

    uri: str
    out: str
    hz: float
    duration_s: float
    rows: int
    blocks: list[BlockReport] = field(default_factory=list)
    interrupted: bool = False
    link_error: str | None = None

    @property
    def dropped(self) -> int:
        return sum(b.dropped for b in self.blocks)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["dropped"] = self.dropped
        return d


# ---- CSV output ------------------------------------------------------------------------------
def check_output_path(out: str | Path) -> Path:
    """Only CSV is written; ``.mcap`` (or any other known binary suffix) is refused."""
    path = Path(out)
    if path.suffix.lower() == ".mcap":
        raise LogPlanError(f"{path}: MCAP output is not supported by logs record; "
                           "write CSV (e.g. --out run.csv)")
    return path


def meta_header(uri: str, plan: Sequence[BlockPlan], names: Sequence[str],
                start_utc: datetime) -> dict[str, Any]:
    """The recording's metadata (the ``.meta.json`` beside the CSV, or its ``#`` line)."""
    from flightctl import __version__

    types = {v.name: v.ctype for b in plan for v in b.variables}
    period = plan[0].period_ms if plan else 0
    return {"format": FORMAT_NAME, "format_version": FORMAT_VERSION, "uri": uri,
            "vars": [{"name": n, "type": types[n]} for n in names],
            "hz": 1000.0 / period if period else None, "period_ms": period,
            "blocks": [b.to_dict() for b in plan], "flightctl_version": __version__,
            "start_utc": start_utc.isoformat(), "units": UNITS_NOTE}


def meta_path_for(csv_path: str | Path) -> Path:
    """Where a recording's metadata goes: ``FILE.csv.meta.json`` beside the CSV."""
    p = Path(csv_path)
    return p.with_name(p.name + ".meta.json")


class CsvSink:
    """Writes the header and one row per packet; flushes on a clock. The metadata (and, at the
    end, the report) go to ``meta_path`` as JSON, so the CSV is plain: its first line is the
    header PlotJuggler and pandas read. Without ``meta_path`` they are ``# {json}`` lines in
    the CSV itself, first and last (``--meta inline``; pandas: ``comment="#"``)."""

    def __init__(self, stream: IO[str], names: Sequence[str], meta: dict[str, Any],
                 meta_path: Path | None = None) -> None:
        self.stream, self.meta, self.meta_path = stream, dict(meta), meta_path
        self.columns = ["t_fw_s", "t_host_s", "block", *names]
        self._col = {n: i for i, n in enumerate(self.columns)}
        self._writer = csv.writer(stream, lineterminator="\n")
        if meta_path is None:
            stream.write("# " + json.dumps(meta, separators=(",", ":")) + "\n")
        else:
            self._write_meta()
        self._writer.writerow(self.columns)
        self.rows = 0
        self._last_flush = time.monotonic()
        self.flush()

    def write(self, t_fw_ms: int, t_host_s: float, block: int,
              data: Mapping[str, float | int]) -> None:
        row: list[str] = [""] * len(self.columns)
        row[0], row[1], row[2] = f"{t_fw_ms / 1000.0:.3f}", f"{t_host_s:.6f}", str(block)
        for name, value in data.items():
            row[self._col[name]] = repr(value)  # exact: float32 -> double is lossless
        self._writer.writerow(row)
        self.rows += 1

    def flush(self, force: bool = True) -> None:
        now = time.monotonic()
        if force or now - self._last_flush >= FLUSH_INTERVAL_S:
            self.stream.flush()
            self._last_flush = now

    def _write_meta(self) -> None:
        assert self.meta_path is not None
        tmp = self.meta_path.with_name(self.meta_path.name + ".tmp")
        tmp.write_text(json.dumps(self.meta, indent=1) + "\n", encoding="utf-8")
        tmp.replace(self.meta_path)

    def trailer(self, report: RecordReport) -> None:
        """The report: into the metadata file, or a final ``# {json}`` line."""
        if self.meta_path is None:
            self.stream.write("# " + json.dumps({"report": report.to_dict()},
                                                separators=(",", ":")) + "\n")
        else:
            self.meta["report"] = report.to_dict()
            self._write_meta()
        self.flush()


# ---- recording (cflib) -----------------------------------------------------------------------
@dataclass
class _Packet:
    t_host: float
    block: int
    raw_ts: int
    data: dict[str, float | int]


@contextlib.contextmanager
def connect(uri: str, timeout_s: float = 15.0, retries: int = 1,
            cache_dir: str | Path | None = None) -> Iterator[Any]:
    """``open_crazyflie`` (connect deadline, closes on exit) with ``retries`` more attempts
    on failure; a missing Crazyradio is not retried."""
    from flightctl.link.session import open_crazyflie

    last: LinkError | None = None
    for _ in range(retries + 1):
        stack = contextlib.ExitStack()
        try:
            cf = stack.enter_context(open_crazyflie(uri, timeout_s, cache_dir))
        except LinkError as exc:
            stack.close()
            last = exc
            if "Crazyradio" in str(exc):
                raise
            continue
        with stack:
            yield cf
        return
    raise LinkError(f"could not connect after {retries + 1} attempts: {last}")


def toc_types(cf: Any) -> dict[str, str]:
    """``{"group.name": ctype}`` of every variable in the connected Crazyflie's log TOC."""
    return {f"{group}.{name}": element.ctype
            for group, members in cf.log.toc.toc.items() for name, element in members.items()}


class _Session:
    """The running blocks of one recording: callbacks queue packets for the writer thread."""

    def __init__(self, cf: Any, plan: Sequence[BlockPlan]) -> None:
        self.cf, self.plan = cf, plan
        self.packets: queue.Queue[_Packet] = queue.Queue()
        self.started_at: dict[int, float] = {}
        self.errors: list[str] = []
        self.lost = threading.Event()
        self._started = threading.Event()
        self._configs: list[Any] = []

    def start(self) -> None:
        from cflib.crazyflie.log import LogConfig

        self.cf.connection_lost.add_callback(self._on_lost)
        for block in self.plan:
            config = LogConfig(f"flightctl_rec{block.index}", period_in_ms=block.period_ms)
            for var in block.variables:
                config.add_variable(var.name, var.ctype)
            try:
                self.cf.log.add_config(config)
            except (AttributeError, KeyError) as exc:
                raise LinkError(f"cflib refused log block {block.index}: {exc}") from exc
            config.data_received_cb.add_callback(self._data_cb(block.index))
            config.started_cb.add_callback(self._started_cb(block.index))
            config.error_cb.add_callback(self._error_cb(block.index))
            self._configs.append(config)
        for config in self._configs:
            config.start()
        if not self._started.wait(START_TIMEOUT_S) or self.errors:
            missing = [b.index for b in self.plan if b.index not in self.started_at]
            why = "; ".join(self.errors) or f"no start confirmation for blocks {missing}"
            raise LinkError(f"log blocks did not start within {START_TIMEOUT_S:.0f} s: {why}")

    def log_id(self, block: int) -> int:
        return int(self._configs[block].id) if block < len(self._configs) else -1

    def _data_cb(self, block: int) -> Any:
        def cb(timestamp: int, data: dict[str, float | int], _: Any) -> None:
            self.packets.put(_Packet(time.monotonic(), block, int(timestamp), dict(data)))
        return cb

    def _started_cb(self, block: int) -> Any:
        def cb(_: Any, started: bool) -> None:
            if started and block not in self.started_at:
                self.started_at[block] = time.monotonic()
                if len(self.started_at) == len(self.plan):
                    self._started.set()
            elif not started and block not in self.started_at:
                self.errors.append(f"block {block} start refused by the firmware")
                self._started.set()
        return cb

    def _error_cb(self, block: int) -> Any:
        def cb(_: Any, msg: str) -> None:
            self.errors.append(f"block {block}: {msg}")
            self._started.set()
        return cb

    def _on_lost(self, _uri: str, msg: str) -> None:
        self.errors.append(str(msg).strip().splitlines()[0] if str(msg).strip() else "lost")
        self.lost.set()

    def stop(self) -> None:
        """Stop and delete every block, waiting briefly for the firmware's replies."""
        if self.lost.is_set():
            return
        for config in self._configs:
            with contextlib.suppress(Exception):
                config.stop()
                config.delete()
        deadline = time.monotonic() + STOP_TIMEOUT_S
        while any(c.added for c in self._configs) and time.monotonic() < deadline:
            time.sleep(0.01)


class _Writer:
    """Drains queued packets into the CSV and the per-block counters (one thread)."""

    def __init__(self, sink: CsvSink, plan: Sequence[BlockPlan], t0: float) -> None:
        self.sink, self.t0 = sink, t0
        self.unwrap = TimestampUnwrapper()
        self.counters = [BlockCounter(b.period_ms) for b in plan]

    def drain(self, packets: queue.Queue[_Packet], wait_s: float) -> None:
        try:
            packet = packets.get(timeout=wait_s) if wait_s > 0 else packets.get_nowait()
        except queue.Empty:
            self.sink.flush(force=False)
            return
        while True:
            t_ms = self.unwrap(packet.raw_ts)
            self.counters[packet.block].add(t_ms)
            self.sink.write(t_ms, packet.t_host - self.t0, packet.block, packet.data)
            try:
                packet = packets.get_nowait()
            except queue.Empty:
                break
        self.sink.flush(force=False)

    @property
    def dropped(self) -> int:
        return sum(c.dropped for c in self.counters)


def _progress(enabled: bool, duration_s: float | None) -> Any:
    from tqdm import tqdm

    fmt = ("{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s, {postfix}" if duration_s
           else "{desc}: {elapsed}, {postfix} (Ctrl-C stops)")
    return tqdm(total=duration_s, file=sys.stderr, disable=not enabled, desc="recording",
                bar_format=fmt, leave=False)


@contextlib.contextmanager
def _ctrl_c_flag() -> Iterator[threading.Event]:
    """Ctrl-C sets the event instead of raising KeyboardInterrupt wherever the main thread is
    (inside tqdm's or a queue's lock, it could leave the recorder stuck); outside the main
    thread (no signal handlers there) the event is simply never set."""
    flag = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return
    old = signal.signal(signal.SIGINT, lambda signum, frame: flag.set())
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, old)


def _run_loop(session: _Session, writer: _Writer, duration_s: float | None,
              progress: bool) -> tuple[float, bool]:
    """Write packets until the duration, Ctrl-C or a lost link; (stop time, interrupted)."""
    t_begin = max(session.started_at.values())
    with _progress(progress, duration_s) as bar, _ctrl_c_flag() as interrupted:
        shown = 0.0
        while not session.lost.is_set() and not interrupted.is_set():
            now = time.monotonic()
            if duration_s is not None and now - t_begin >= duration_s:
                break
            writer.drain(session.packets, FLUSH_INTERVAL_S)
            elapsed = min(time.monotonic() - t_begin, duration_s or math.inf)
            bar.update(elapsed - shown)
            shown = elapsed
            bar.set_postfix_str(f"{writer.sink.rows} rows, {writer.dropped} dropped",
                                refresh=False)
        return time.monotonic(), interrupted.is_set()


def _expected(window_s: float, period_ms: int) -> int:
    """Samples a block sends in ``window_s`` after its start (the first one at the start)."""
    return math.floor(window_s * 1000.0 / period_ms) + 1


def _report(uri: str, out: Path, plan: Sequence[BlockPlan], session: _Session, writer: _Writer,
            t_stop: float, interrupted: bool) -> RecordReport:
    t_begin = max(session.started_at.values())
    blocks = [BlockReport(b.index, session.log_id(b.index), b.names, b.size, b.period_ms,
                          expected=_expected(t_stop - session.started_at[b.index],
                                             b.period_ms),
                          received=c.received, dropped=c.dropped, late=c.late)
              for b, c in zip(plan, writer.counters, strict=True)]
    return RecordReport(uri, str(out), 1000.0 / plan[0].period_ms, round(t_stop - t_begin, 3),
                        writer.sink.rows, blocks, interrupted,
                        "; ".join(session.errors) if session.lost.is_set() else None)


def record(uri: str, names: Sequence[str], hz: float, duration_s: float | None,
           out: str | Path, progress: bool = True, cache_dir: str | Path | None = None,
           timeout_s: float = 15.0, retries: int = 1, meta_inline: bool = False
           ) -> RecordReport:
    """Record ``names`` at ``hz`` for ``duration_s`` (None: until Ctrl-C) to the CSV ``out``,
    its metadata beside it (:func:`meta_path_for`) or, ``meta_inline``, in ``#`` lines.

    Raises ``LogPlanError`` (before anything is written) for bad variables, rate or output
    path, and ``LinkError`` when the Crazyflie cannot be reached or refuses the blocks. A link
    lost while recording ends the recording; the report's ``link_error`` says so."""
    path = check_output_path(out)
    period_ms_for(hz)
    if duration_s is not None and not duration_s > 0:
        raise LogPlanError(f"--duration must be > 0 s, got {duration_s:g}")
    with connect(uri, timeout_s, retries, cache_dir) as cf:
        plan = plan_blocks(list(names), toc_types(cf), hz)
        start_utc = datetime.now(UTC)
        t0 = time.monotonic()
        with path.open("w", encoding="utf-8", newline="") as stream:
            sink = CsvSink(stream, names, meta_header(uri, plan, names, start_utc),
                           None if meta_inline else meta_path_for(path))
            writer = _Writer(sink, plan, t0)
            session = _Session(cf, plan)
            try:
                session.start()
                t_stop, interrupted = _run_loop(session, writer, duration_s, progress)
            finally:
                session.stop()
                writer.drain(session.packets, 0.0)
            report = _report(uri, path, plan, session, writer, t_stop, interrupted)
            sink.trailer(report)
    return report
