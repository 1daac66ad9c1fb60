"""`flightctl mc`: a seeded, reproducible Monte Carlo of landings in the lock-step simulator.

Run ``i`` of a spec flies one landing mission with seed ``spec.seed + i`` (the noise, the link
impairments and the wind all derive from it), so a run's result depends only on (spec, i):
the same on any backend, in any order, on any number of workers.

- ``actuation="attitude"`` (default): attitude setpoints through the simulated firmware
  (onboard PID at 500 Hz, plant at 1 kHz; ``sim.lockstep_landing.run_landing_firmware``), the
  path a real Crazyflie flies. ``"motors"``: motor commands on the plant
  (``run_landing``, the paper's setup; it does not survive link latency, see the notes).
- Success is the product's landing definition (``summary["landed"]``,
  :mod:`flightctl.landing`). A failure's reason is the mission's final phase, plus the landing
  checks the first touchdown failed (``"LANDED:on_deck"``, ``"APPROACH"``).
- Results: ``OUT/results.jsonl``, one line per finished run keyed by the spec's hash and the run
  index, appended as runs finish; a rerun of the same spec executes only the missing indices.
  ``OUT/mc-<hash>-<runs>.json`` holds the spec and its aggregate; plots go to ``OUT/<hash>/``.
- Backends: ``local`` (a process pool; ``workers=1`` runs in this process) and ``dask``
  (``distributed.Client(address)``; without an address a LocalCluster of ``workers``
  processes). Cluster workers need flightctl installed (``pip install -e '.[dask]'``).

The core of flightctl never imports ``sim``; this module imports it only inside the worker
function, like the CLI's other simulation commands.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from flightctl.control.condensed import QP_BACKENDS
from flightctl.errors import ConfigError

BACKENDS = ("local", "dask")
ACTUATIONS = ("attitude", "motors")
FIRMWARES = ("imitation", "real")
PLANTS = ("sitl", "crazyflow:so_rpy", "crazyflow:so_rpy_rotor")
RESULTS_FILE = "results.jsonl"
SCHEMA = 3          # bump when a run's result for the same spec would change meaning
SUCCESS_GOAL = 0.9  # the sweep reports the highest speed at or above this success rate
VOLATILE_KEYS = ("wall_s", "cpu_s", "tick_cpu_ms")  # measurements, not results


@dataclass(frozen=True)
class MCSpec:
    """What one Monte Carlo flies; run ``i`` uses seed ``seed + i``."""

    scenario: str = "line"
    path_file: str | None = None
    speed_mps: float = 1.0
    noise: str = "seed"
    latency_s: float = 0.0
    loss: float = 0.0
    wind_mps: float = 0.0
    seed: int = 0
    actuation: str = "attitude"
    duration_s: float = 30.0
    firmware: str = "imitation"
    mass_scale: float = 1.0
    thrust_scale: float = 1.0
    actuation_delay_s: float = 0.0
    plant: str = "sitl"      # or crazyflow:so_rpy / crazyflow:so_rpy_rotor (attitude only)
    friction_mu: float = 0.8  # the drone's feet on the deck and the floor
    # The flight's attitude-loop model (tau [s], dead time [s], DC gain) from a `flightctl
    # identify` file; None: the default model.
    attitude_loop: tuple[float, float, float] | None = None
    # The platform's fixes: 0 Hz is a fix every control tick with the noise profile's sigma;
    # a rate gives a beacon of that rate, noise (horizontal sigma [m], velocity [m/s]) and
    # measurement-to-arrival latency [s].
    beacon_rate_hz: float = 0.0
    beacon_noise_m: float = 0.02
    beacon_vel_noise_mps: float = 0.02
    beacon_latency_s: float = 0.0
    platform_model: str | None = None   # None: the flight config's (turn below 100 Hz)
    qp_solver: str = "osqp"              # both MPCs' QP solver: osqp or daqp
    _path_digest: str = field(default="", repr=False)

    def __post_init__(self) -> None:
        if self.actuation not in ACTUATIONS:
            raise ConfigError(f"actuation must be one of {ACTUATIONS}, got {self.actuation!r}")
        if self.firmware not in FIRMWARES:
            raise ConfigError(f"firmware must be one of {FIRMWARES}, got {self.firmware!r}")
        if self.firmware == "real" and self.actuation != "attitude":
            raise ConfigError("--firmware real needs --actuation attitude (the motor path has "
                              "no firmware)")
        for name in ("mass_scale", "thrust_scale"):
            value = getattr(self, name)
            if not 0.3 <= value <= 3.0:
                raise ConfigError(f"--{name.replace('_', '-')} must be within [0.3, 3], got "
                                  f"{value}")
            if value != 1.0 and self.actuation != "attitude":
                raise ConfigError(f"--{name.replace('_', '-')} needs --actuation attitude")
        if self.plant not in PLANTS:
            raise ConfigError(f"plant must be one of {PLANTS}, got {self.plant!r}")
        if self.plant != "sitl" and (self.actuation != "attitude" or self.firmware != "imitation"
                                     or self.mass_scale != 1.0 or self.thrust_scale != 1.0):
            raise ConfigError(f"--plant {self.plant} brings its own attitude loop, mass and "
                              "thrust: only with --actuation attitude, no --firmware real, "
                              "no mass or thrust scale")
        if not 0.0 <= self.friction_mu <= 100.0:
            raise ConfigError(f"--friction must be within [0, 100], got {self.friction_mu:g}")
        if not 0.0 <= self.actuation_delay_s <= 0.5:
            raise ConfigError(f"--actuation-delay-ms must be within [0, 500], got "
                              f"{self.actuation_delay_s * 1e3:g}")
        if not (self.beacon_rate_hz == 0.0 or 0.1 <= self.beacon_rate_hz <= 1000.0):
            raise ConfigError(f"--beacon-rate must be within [0.1, 1000] Hz, got "
                              f"{self.beacon_rate_hz:g}")
        if self.platform_model not in (None, "route", "imm", "turn", "jerk"):
            raise ConfigError(f"platform model must be route, imm, turn or jerk, got "
                              f"{self.platform_model!r}")
        if self.qp_solver not in QP_BACKENDS:
            raise ConfigError(f"QP solver must be one of {', '.join(QP_BACKENDS)}, got "
                              f"{self.qp_solver!r}")
        if self.noise not in ("none", "seed"):
            raise ConfigError(f"noise must be none or seed, got {self.noise!r}")
        if not self.speed_mps >= 0:
            raise ConfigError(f"speed must be >= 0 m/s, got {self.speed_mps}")
        if not self.latency_s >= 0:
            raise ConfigError(f"latency must be >= 0, got {self.latency_s} s")
        if not 0.0 <= self.loss < 1.0:
            raise ConfigError(f"loss must be in [0, 1), got {self.loss}")
        if not self.wind_mps >= 0:
            raise ConfigError(f"wind must be >= 0 m/s, got {self.wind_mps}")
        if not self.duration_s > 0:
            raise ConfigError(f"duration must be positive, got {self.duration_s} s")
        if self.path_file is not None and not self._path_digest:
            p = Path(self.path_file)
            if not p.is_file():
                raise ConfigError(f"path file not found: {self.path_file}")
            object.__setattr__(self, "_path_digest",
                               hashlib.sha256(p.read_bytes()).hexdigest()[:16])

    def describe(self) -> dict[str, Any]:
        """The spec as JSON-able data (without the private path digest)."""
        return {k: v for k, v in asdict(self).items() if not k.startswith("_")}

    def key(self) -> str:
        """A short hash of everything that determines the runs' results (the path file by
        content, not by name)."""
        data = {**self.describe(), "path_file": self._path_digest or None, "schema": SCHEMA}
        text = json.dumps(data, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:12]

    @property
    def label(self) -> str:
        if self.path_file:
            return f"{Path(self.path_file).name} (its own timing)"
        return f"{self.scenario} {self.speed_mps:g} m/s"


# ---- one run (executed in a worker process) ---------------------------------------------

_CACHE: dict[Any, Any] = {}


def _vehicle() -> Any:
    from flightctl.vehicle import load_vehicle

    if "vehicle" not in _CACHE:
        _CACHE["vehicle"] = load_vehicle()
    return _CACHE["vehicle"]


def _path(spec: MCSpec) -> Any:
    from sim.paths import make_path

    key = ("path", spec.scenario, spec.path_file, spec.speed_mps)
    if key not in _CACHE:
        _CACHE[key] = make_path(None if spec.path_file else spec.scenario, spec.path_file,
                                spec.speed_mps)
    return _CACHE[key]


def run_one(job: tuple[MCSpec, int]) -> dict[str, Any]:
    """Fly run ``index`` of ``spec``; the result row written to the results file."""
    from flightctl.flightconfig import FlightConfig, PlatformModel
    from flightctl.realtime import single_threaded_blas
    from sim.lockstep_landing import LandingRunConfig, run_landing, run_landing_firmware

    spec, index = job
    cfg = LandingRunConfig(noise=spec.noise, seed=spec.seed + index,
                           duration_s=spec.duration_s, latency_s=spec.latency_s,
                           loss=spec.loss, wind_mps=spec.wind_mps, firmware=spec.firmware,
                           mass_scale=spec.mass_scale, thrust_scale=spec.thrust_scale,
                           actuation_delay_s=spec.actuation_delay_s, plant=spec.plant,
                           friction_mu=spec.friction_mu, **beacon_fields(spec))
    flight = FlightConfig().with_qp_solver(spec.qp_solver)
    if spec.platform_model is not None:
        flight = flight.with_(platform_model=PlatformModel(spec.platform_model))
    if spec.attitude_loop is not None:
        tau, dead, gain = spec.attitude_loop
        flight = flight.with_(attitude_loop=replace(flight.attitude_loop, tau_s=tau,
                                                    fit_dead_time_s=dead, gain=gain))
    t0, c0 = time.perf_counter(), time.process_time()
    with single_threaded_blas():
        if spec.actuation == "attitude":
            s = run_landing_firmware(_vehicle(), spec.scenario, flight, cfg,
                                     spec.speed_mps, spec.path_file)
        else:
            s = run_landing(_vehicle(), _path(spec), flight, cfg)
    return row_from_summary(spec, index, s, time.perf_counter() - t0,
                            time.process_time() - c0)


def beacon_fields(spec: MCSpec) -> dict[str, Any]:
    """The LandingRunConfig fields of the spec's platform fixes."""
    if spec.beacon_rate_hz == 0.0:
        return {}
    return {"fix_hz": spec.beacon_rate_hz, "beacon_noise_m": spec.beacon_noise_m,
            "beacon_vel_noise_mps": spec.beacon_vel_noise_mps,
            "beacon_latency_s": spec.beacon_latency_s}


def row_from_summary(spec: MCSpec, index: int, s: dict[str, Any],
                     wall_s: float = 0.0, cpu_s: float = 0.0) -> dict[str, Any]:
    """The compact per-run record of a landing summary."""
    failed = [k for k, ok in (s.get("landing_checks") or {}).items() if not ok]
    imp = s.get("impairments") or {}
    return {
        "spec": spec.key(), "index": index, "seed": spec.seed + index,
        "landed": bool(s["landed"]), "final_phase": s["final_phase"],
        "failed_checks": failed, "reason": None if s["landed"] else failure_reason(
            s["final_phase"], failed),
        "time_to_land_s": s["time_to_land_s"],
        "touchdown_offset_m": s["touchdown_offset_m"], "rel_speed_mps": s["rel_speed_mps"],
        "tilt_deg": s["tilt_deg"], "touchdown_source": s["touchdown_source"],
        "aborts": s["aborts"], "ticks": s["ticks"],
        "telemetry_lost": imp.get("telemetry_lost", 0),
        "setpoints_lost": imp.get("setpoints_lost", 0),
        "failed_solves": int(s.get("mpc_failed_solves", 0)),
        "tick_cpu_ms": {k: round(float(v), 4) for k, v in (s.get("tick_cpu_ms") or {}).items()},
        "wall_s": round(wall_s, 4), "cpu_s": round(cpu_s, 4),
    }


def failure_reason(final_phase: str, failed_checks: Sequence[str]) -> str:
    """``PHASE`` or ``PHASE:check,check`` (the first touchdown's failed landing checks)."""
    return final_phase + (":" + ",".join(failed_checks) if failed_checks else "")


def deterministic(row: dict[str, Any]) -> dict[str, Any]:
    """A row without its measurements (wall time): what identical seeds must reproduce."""
    return {k: v for k, v in row.items() if k not in VOLATILE_KEYS}


# ---- statistics ---------------------------------------------------------------------------

def wilson(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval for ``k`` successes in ``n`` trials (default 95 %)."""
    if n <= 0:
        return (0.0, 1.0)
    if not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    p = k / n
    z2 = z * z
    d = 1 + z2 / n
    c = (p + z2 / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / d
    return (0.0 if k == 0 else max(0.0, c - h), 1.0 if k == n else min(1.0, c + h))


def _pcts(values: Sequence[float | None], qs: Sequence[int] = (50, 95)) -> dict[str, float | None]:
    a = np.asarray([v for v in values if v is not None], float)
    out: dict[str, float | None] = {f"p{q}": float(np.percentile(a, q)) if a.size else None
                                    for q in qs}
    out["max"] = float(a.max()) if a.size else None
    return out


def aggregate(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Success rate, Wilson 95 % interval, time to land, failures and touchdown offsets."""
    n = len(rows)
    landed = sum(1 for r in rows if r["landed"])
    lo, hi = wilson(landed, n)
    failures = Counter(r["reason"] for r in rows if not r["landed"])
    td = [r for r in rows if r["touchdown_offset_m"] is not None]
    off = np.asarray([r["touchdown_offset_m"] for r in td], float).reshape(-1, 2)
    radial = np.hypot(off[:, 0], off[:, 1]) if off.size else np.zeros(0)

    def stats(a: np.ndarray) -> dict[str, float | None]:
        if not a.size:
            return {"mean": None, "std": None, "p95_abs": None}
        return {"mean": float(a.mean()), "std": float(a.std()),
                "p95_abs": float(np.percentile(np.abs(a), 95))}

    speeds = np.asarray([r["rel_speed_mps"] for r in td if r["rel_speed_mps"] is not None],
                        float).reshape(-1, 2)
    return {
        "runs": n, "landed": landed, "success_rate": landed / n if n else 0.0,
        "ci95": [lo, hi],
        "time_to_land_s": _pcts([r["time_to_land_s"] for r in rows if r["landed"]]),
        "failures": dict(failures.most_common()),
        "touchdown_offset_m": {"dx": stats(off[:, 0]), "dy": stats(off[:, 1]),
                               "radial": _pcts(list(radial))},
        "rel_speed_mps": {"horizontal": _pcts(list(speeds[:, 0])),
                          "vertical": _pcts(list(speeds[:, 1]))},
        "touchdowns": len(td),
        "aborts": int(sum(r["aborts"] for r in rows)),
        "wall_s_per_run": _pcts([r.get("wall_s") for r in rows]),
        "cpu_s_per_run": _pcts([r.get("cpu_s") for r in rows]),
        "cpu_s_total": round(float(sum(r.get("cpu_s") or 0.0 for r in rows)), 2),
        "failed_solves": int(sum(r.get("failed_solves", 0) for r in rows)),
        "tick_cpu_ms": {q: _pcts([(r.get("tick_cpu_ms") or {}).get(q) for r in rows])["p50"]
                        for q in ("p50", "p99")},
    }


# ---- execution backends -------------------------------------------------------------------

def map_unordered(fn: Callable[[Any], Any], jobs: Sequence[Any], backend: str = "local",
                  workers: int = 2, address: str | None = None) -> Iterator[Any]:
    """Yield ``fn(job)`` for every job as each finishes (any order).

    ``local``: ``workers`` processes (1: this process). ``dask``: the cluster at ``address``
    (``tcp://HOST:PORT``), or a LocalCluster of ``workers`` processes when None. ``fn`` must be
    a module-level function importable on the workers."""
    if backend not in BACKENDS:
        raise ConfigError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if workers < 1:
        raise ConfigError(f"workers must be >= 1, got {workers}")
    if not jobs:
        return
    if backend == "dask":
        yield from _dask_map(fn, jobs, workers, address)
    elif workers == 1:
        for job in jobs:
            yield fn(job)
    else:
        from concurrent.futures import ProcessPoolExecutor, as_completed

        pool = ProcessPoolExecutor(min(workers, len(jobs)))
        try:
            futures = [pool.submit(fn, job) for job in jobs]
            for fut in as_completed(futures):
                yield fut.result()
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def _dask_map(fn: Callable[[Any], Any], jobs: Sequence[Any], workers: int,
              address: str | None) -> Iterator[Any]:
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError as exc:  # pragma: no cover - dask is an optional extra
        raise ConfigError("the dask backend needs dask[distributed]: "
                          "pip install -e '.[dask]'") from exc
    cluster = None
    if address is None:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=None)
        client = Client(cluster)
    else:
        try:
            client = Client(address, timeout=30)
        except OSError as exc:
            raise ConfigError(f"cannot reach the dask scheduler at {address}: {exc}") from exc
    try:
        futures = client.map(fn, list(jobs), pure=False)
        try:
            for fut in as_completed(futures):
                yield fut.result()
        finally:
            client.cancel(futures)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


# ---- the results file ---------------------------------------------------------------------

def load_rows(results: Path) -> dict[tuple[str, int], dict[str, Any]]:
    """Finished runs by (spec hash, index); a line cut by an interruption is ignored."""
    done: dict[tuple[str, int], dict[str, Any]] = {}
    if not results.exists():
        return done
    for line in results.read_text(encoding="utf-8").splitlines():
        try:
            row = json.loads(line)
            done.setdefault((str(row["spec"]), int(row["index"])), row)
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            continue
    return done


def _execute(specs: Sequence[MCSpec], runs: int, backend: str, workers: int,
             address: str | None, out_dir: Path, progress: bool,
             run_fn: Callable[[tuple[MCSpec, int]], dict[str, Any]] = run_one
             ) -> tuple[dict[str, list[dict[str, Any]]], int, float]:
    """Run what is missing of ``runs`` runs of each spec; return the rows per spec key (by
    index), how many ran now, and the wall time."""
    from tqdm import tqdm

    if runs < 1:
        raise ConfigError(f"runs must be >= 1, got {runs}")
    out_dir.mkdir(parents=True, exist_ok=True)
    results = out_dir / RESULTS_FILE
    done = load_rows(results)
    todo = [(s, i) for s in specs for i in range(runs) if (s.key(), i) not in done]
    t0 = time.perf_counter()
    # Fix the cut of an interrupted last line before appending.
    if results.exists() and results.stat().st_size and \
            not results.read_bytes().endswith(b"\n"):
        with results.open("a", encoding="utf-8") as fh:
            fh.write("\n")
    with results.open("a", encoding="utf-8") as fh, \
            tqdm(total=len(todo), disable=not progress, desc="mc", unit="run",
                 dynamic_ncols=True) as bar:
        for row in map_unordered(run_fn, todo, backend, workers, address):
            done[(row["spec"], row["index"])] = row
            fh.write(json.dumps(row) + "\n")
            fh.flush()
            bar.update()
            if not row["landed"]:
                bar.set_postfix_str(f"last failure #{row['index']}: {row['reason']}")
    wall = time.perf_counter() - t0
    per_spec = {s.key(): [done[(s.key(), i)] for i in range(runs)] for s in specs}
    return per_spec, len(todo), wall


def run_mc(spec: MCSpec, runs: int, workers: int = 2, backend: str = "local",
           address: str | None = None, out_dir: str | Path = "out/mc",
           progress: bool = True, plots: bool = True,
           run_fn: Callable[[tuple[MCSpec, int]], dict[str, Any]] = run_one
           ) -> dict[str, Any]:
    """Run (or resume) ``runs`` runs of ``spec``; return the aggregate (see the module
    docstring). ``run_fn`` is for tests (a counting wrapper of :func:`run_one`)."""
    out = Path(out_dir)
    per_spec, computed, wall = _execute([spec], runs, backend, workers, address, out,
                                        progress, run_fn)
    rows = per_spec[spec.key()]
    summary = {"spec": spec.describe(), "spec_key": spec.key(), **aggregate(rows),
               "computed": computed, "resumed": runs - computed, "wall_s": round(wall, 2),
               "backend": backend, "workers": workers,
               "results": str(out / RESULTS_FILE)}
    if plots:
        summary["plots"] = [str(p) for p in mc_plots(rows, out / spec.key(), spec.label)]
    (out / f"mc-{spec.key()}-{runs}.json").write_text(json.dumps(summary, indent=1) + "\n",
                                               encoding="utf-8")
    return summary


def sweep_values(lo: float, hi: float, step: float) -> list[float]:
    """lo, lo + step, ... up to hi inclusive (rounded to 1e-9 so 0.5:3.0:0.25 ends at 3.0)."""
    if not step > 0 or hi < lo:
        raise ConfigError(f"sweep needs LO <= HI and STEP > 0, got {lo}:{hi}:{step}")
    n = math.floor((hi - lo) / step + 1e-9) + 1
    return [round(lo + k * step, 9) for k in range(n)]


def run_sweep(spec: MCSpec, param: str, values: Iterable[float], runs: int, workers: int = 2,
              backend: str = "local", address: str | None = None,
              out_dir: str | Path = "out/mc", progress: bool = True,
              plots: bool = True,
              run_fn: Callable[[tuple[MCSpec, int]], dict[str, Any]] = run_one
              ) -> dict[str, Any]:
    """``runs`` runs at each value of ``param`` (only ``speed``), all on one pool; success
    against the value and the highest value with success >= 90 % (and the highest up to
    which every value has it)."""
    if param != "speed":
        raise ConfigError(f"only speed can be swept, got {param!r}")
    out = Path(out_dir)
    specs = [replace(spec, speed_mps=float(v)) for v in values]
    per_spec, computed, wall = _execute(specs, runs, backend, workers, address, out, progress,
                                        run_fn)
    points = []
    for s in specs:
        agg = aggregate(per_spec[s.key()])
        points.append({"speed_mps": s.speed_mps, "spec_key": s.key(),
                       **{k: agg[k] for k in ("runs", "landed", "success_rate", "ci95",
                                              "time_to_land_s", "failures")}})
    ok = [p["speed_mps"] for p in points if p["success_rate"] >= SUCCESS_GOAL]
    contiguous = None
    for p in points:
        if p["success_rate"] < SUCCESS_GOAL:
            break
        contiguous = p["speed_mps"]
    summary: dict[str, Any] = {
        "spec": {**spec.describe(), "speed_mps": None}, "sweep": points,
        "max_speed_90_mps": max(ok) if ok else None,
        "max_speed_90_contiguous_mps": contiguous,
        "computed": computed, "wall_s": round(wall, 2), "backend": backend,
        "results": str(out / RESULTS_FILE)}
    if plots:
        where = Path(spec.path_file).stem if spec.path_file else spec.scenario
        name = f"sweep_{where}_{specs[0].speed_mps:g}-{specs[-1].speed_mps:g}.png" if specs \
            else "sweep.png"
        summary["plots"] = [str(sweep_plot(points, out / name, spec))]
    return summary


GRID_AXES = {"delay_ms": (10.0, 23.0, 35.0), "thrust_scale": (0.7, 1.0, 1.3),
             "mass_scale": (0.9, 1.0, 1.15)}
"""The robustness grid: dead time added to every setpoint, true rotor thrust / the map's,
true mass / the vehicle file's (a positioning deck adds 15 %)."""


def grid_specs(spec: MCSpec) -> list[MCSpec]:
    """Every cell of :data:`GRID_AXES` on top of ``spec``."""
    return [replace(spec, actuation_delay_s=d / 1e3, thrust_scale=k, mass_scale=m)
            for d in GRID_AXES["delay_ms"] for k in GRID_AXES["thrust_scale"]
            for m in GRID_AXES["mass_scale"]]


def thrust_to_weight(spec: MCSpec) -> float:
    """The simulated vehicle's thrust-to-weight through the firmware: the shipped vehicle's
    1.60 (60000/65535 x 4 x 0.12 N over 28 g) x thrust_scale / mass_scale."""
    from flightctl.vehicle import load_vehicle

    v = load_vehicle()
    return v.max_collective_n / v.weight_n * spec.thrust_scale / spec.mass_scale


def run_grid(spec: MCSpec, runs: int, workers: int = 2, backend: str = "local",
             address: str | None = None, out_dir: str | Path = "out/mc",
             progress: bool = True) -> dict[str, Any]:
    """``runs`` runs in every grid cell, all on one pool; each cell's success with its
    interval, time to land and thrust-to-weight, and the worst cell."""
    out = Path(out_dir)
    specs = grid_specs(spec)
    per_spec, computed, wall = _execute(specs, runs, backend, workers, address, out, progress,
                                        run_one)
    cells = []
    for s in specs:
        agg = aggregate(per_spec[s.key()])
        cells.append({"delay_ms": round(s.actuation_delay_s * 1e3, 3),
                      "thrust_scale": s.thrust_scale, "mass_scale": s.mass_scale,
                      "thrust_to_weight": round(thrust_to_weight(s), 3), "spec_key": s.key(),
                      **{k: agg[k] for k in ("runs", "landed", "success_rate", "ci95",
                                             "time_to_land_s", "failures")}})
    worst = min(cells, key=lambda c: c["success_rate"])
    return {"spec": spec.describe(), "cells": cells, "worst": worst, "computed": computed,
            "wall_s": round(wall, 2)}


# ---- plots --------------------------------------------------------------------------------

def mc_plots(rows: Sequence[dict[str, Any]], out_dir: Path, title: str,
             deck_m: tuple[float, float] = (0.20, 0.10)) -> list[Path]:
    """Touchdown scatter in the deck frame with the deck outline; histograms of the offset
    and of the time to land."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    out_dir.mkdir(parents=True, exist_ok=True)
    files = []
    td = [r for r in rows if r["touchdown_offset_m"] is not None]
    ok = np.asarray([r["touchdown_offset_m"] for r in td if r["landed"]], float).reshape(-1, 2)
    bad = np.asarray([r["touchdown_offset_m"] for r in td if not r["landed"]],
                     float).reshape(-1, 2)
    n, k = len(rows), sum(1 for r in rows if r["landed"])

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    length, width = deck_m
    ax.add_patch(Rectangle((-length / 2 * 100, -width / 2 * 100), length * 100, width * 100,
                           fill=False, lw=1.5, color="k", label="deck"))
    m = 1.0
    ax.add_patch(Rectangle((-(length / 2 * 100 - m), -(width / 2 * 100 - m)),
                           length * 100 - 2 * m, width * 100 - 2 * m, fill=False, lw=0.8,
                           ls="--", color="0.5", label="1 cm margin"))
    if ok.size:
        ax.plot(ok[:, 0] * 100, ok[:, 1] * 100, ".", ms=4, alpha=0.6, color="C0",
                label=f"landed ({k})")
    if bad.size:
        ax.plot(bad[:, 0] * 100, bad[:, 1] * 100, "x", ms=5, color="C3",
                label=f"failed ({len(bad)})")
    both = np.r_[ok, bad]
    # Zoom on the deck: at most 30 cm out; touchdowns beyond are counted in the title.
    lim_x = min(max(length * 60, float(np.max(np.abs(both[:, 0]))) * 110 if td else 0.0), 30.0)
    lim_y = min(max(width * 80, float(np.max(np.abs(both[:, 1]))) * 110 if td else 0.0), 30.0)
    outside = int(np.sum((np.abs(both[:, 0]) * 100 > lim_x) | (np.abs(both[:, 1]) * 100 > lim_y)))
    ax.set_xlim(-lim_x, lim_x)
    ax.set_ylim(-lim_y, lim_y)
    ax.set_aspect("equal")
    ax.set_xlabel("dx along the heading [cm]")
    ax.set_ylabel("dy [cm]")
    ax.set_title(f"touchdowns in the deck frame: {title}, {k}/{n} landed"
                 + (f" ({outside} off the view)" if outside else ""), fontsize=10)
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)
    files.append(_save(fig, out_dir / "touchdown_scatter.png"))

    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    allo = np.r_[ok, bad] if td else np.zeros((0, 2))
    if allo.size:
        ax.hist(allo[:, 0] * 100, bins=40, alpha=0.6, label="dx (heading)")
        ax.hist(allo[:, 1] * 100, bins=40, alpha=0.6, label="dy")
        ax.legend()
    ax.set_xlabel("touchdown offset [cm]")
    ax.set_ylabel("runs")
    ax.set_title(f"touchdown offset: {title}")
    files.append(_save(fig, out_dir / "offset_hist.png"))

    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    times = [r["time_to_land_s"] for r in rows if r["landed"] and r["time_to_land_s"]]
    if times:
        ax.hist(times, bins=40, color="C2")
        for q, ls in ((50, "-"), (95, "--")):
            ax.axvline(float(np.percentile(times, q)), color="k", ls=ls, lw=1, label=f"p{q}")
        ax.legend()
    ax.set_xlabel("time to land from APPROACH [s]")
    ax.set_ylabel("runs")
    ax.set_title(f"time to land: {title}")
    files.append(_save(fig, out_dir / "time_to_land_hist.png"))
    return files


def sweep_plot(points: Sequence[dict[str, Any]], path: Path, spec: MCSpec) -> Path:
    """Success rate with its 95 % interval against platform speed, the 90 % line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    v = np.asarray([p["speed_mps"] for p in points])
    s = np.asarray([p["success_rate"] for p in points]) * 100
    lo = np.asarray([p["ci95"][0] for p in points]) * 100
    hi = np.asarray([p["ci95"][1] for p in points]) * 100
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    ax.errorbar(v, s, yerr=[s - lo, hi - s], fmt="o-", capsize=3, label="success (95 % CI)")
    ax.axhline(SUCCESS_GOAL * 100, color="C3", ls="--", lw=1, label="90 %")
    ax.set_xlabel("platform speed [m/s]")
    ax.set_ylabel("landed [%]")
    ax.set_ylim(-2, 102)
    where = Path(spec.path_file).name if spec.path_file else spec.scenario
    ax.set_title(f"{where}, {points[0]['runs'] if points else 0} runs per speed, "
                 f"{spec.latency_s * 1e3:g} ms, {spec.loss * 100:g} % loss, "
                 f"wind {spec.wind_mps:g} m/s")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left")
    return _save(fig, path)


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
