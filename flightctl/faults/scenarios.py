"""The fault scenarios as data: name, group, what is injected when, and the expected outcome
as a predicate over the :class:`~flightctl.faults.runner.Run` (the ground station's summary and
events, the SITL's ground truth: touchdowns, supervisor history, faults applied).

An injection is an *action* fired by the ground station at the first tick ``delay_s`` after the
loop enters ``phase``: a SITL fault (``sim/world.py``'s ``FAULT_KINDS``, sent to the world's
fault-control port) or a signal to the ground station itself (SIGINT = the operator's Ctrl-C,
SIGKILL = ``kill -9``). Compute faults are :class:`~flightctl.faults.inject.ComputeFaults`
windows. World options (``--loss``, ``--fault KIND:AT:DUR``) apply from the start.

Judges never read the flight log's format; the kill -9 check only asks
:func:`flightctl.flightlog.recorder.read_log` for its rows.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from flightctl.faults.runner import Run

Verdict = tuple[bool, str]
Judge = Callable[["Run"], Verdict]

DETECT_S = 0.1
"""The required detection bound for corrupt telemetry [s]."""
"""(Frozen values cannot be told from steady ones before SafetyConfig.frozen_telemetry_s,
also 100 ms: the loop counts a freeze from the first sample that carried the values, so the
rule fires about 100 ms after the onset and the bound is tight by construction.)"""
LEVEL_OUT_S, LOCK_S, WATCHDOG_TOL_S = 0.5, 2.0, 0.3
"""The firmware watchdog after the last setpoint, and the tolerance judged on a loaded machine."""
KILL_LOG_BOUND_S = 0.25
"""The log must hold rows up to this close to the kill (its crash-safety bound is 0.1 s; the
rest is the tick in flight and the SITL-free margin on a loaded machine)."""


@dataclass(frozen=True)
class Scenario:
    name: str
    group: str
    expected: str
    judge: Judge
    world_args: tuple[str, ...] = ()
    actions: tuple[dict[str, Any], ...] = ()
    compute: dict[str, Any] | None = None
    settle_s: float = 1.2
    max_duration_s: float = 30.0
    tags: frozenset[str] = field(default_factory=frozenset)


# ---- helpers ---------------------------------------------------------------------------------
def sitl(phase: str, kind: str, delay_s: float = 0.0, duration_s: float = 0.0,
         value: float | str = 0.0) -> dict[str, Any]:
    """An action: the SITL fault ``kind`` at ``delay_s`` into ``phase``."""
    return {"type": "sitl", "phase": phase, "delay_s": delay_s,
            "fault": {"kind": kind, "duration_s": duration_s, "value": value}}


def sig(phase: str, name: str, delay_s: float = 0.0) -> dict[str, Any]:
    """An action: signal ``name`` to the ground station at ``delay_s`` into ``phase``."""
    return {"type": "signal", "phase": phase, "delay_s": delay_s, "signal": name}


def _all(*checks: tuple[bool, str]) -> Verdict:
    """Pass if every check passes; observed text: every check's text, failures marked."""
    ok = all(c for c, _ in checks)
    return ok, "; ".join(text if c else f"NOT {text}" for c, text in checks)


def _ended(r: Run) -> tuple[bool, str]:
    return r.returncode == 0 and r.result is not None, \
        f"station exit {r.returncode}" + ("" if r.result is not None else ", no result")


def _landed(r: Run, deck: bool = False) -> tuple[bool, str]:
    """LANDED (on the deck by the landing definition with ``deck``), having flown (the
    supervisor was Flying) and come down (the world recorded a touchdown)."""
    where = r.came_down
    flew = any(s == "FLYING" for _, s in r.supervisor_history)
    text = f"final {r.final_phase}, down on {where}" + ("" if flew else " (never flew)")
    if deck:
        return r.landed_on_deck and flew, text + (" (landing ok)" if r.landed_on_deck else "")
    return r.final_phase == "LANDED" and flew and where != "air", text


def _not_locked(r: Run) -> tuple[bool, str]:
    locks = r.locks()
    if not locks:
        return True, "never locked"
    return not r.locked_by_us(), f"locked at {locks[0]:.2f} s (world)" + \
        (" by our doing" if r.locked_by_us() else ", by the outage's watchdog")


def _hold_or_land(r: Run, after: float | None, prefixes: tuple[str, ...]) -> tuple[bool, str]:
    reasons = [x for x in r.reasons(after if after is not None else 0.0)
               if x.startswith(prefixes)]
    land = "LAND_IN_PLACE" in r.phases
    return bool(reasons), ("safety " + ",".join(dict.fromkeys(reasons)) if reasons
                           else "no safety action") + ("; landed in place" if land else "")


def _reason(r: Run, prefix: str, after: float | None = None) -> tuple[bool, str]:
    found = [x for x in r.reasons(after if after is not None else 0.0) if x.startswith(prefix)]
    return bool(found), f"{prefix}* raised" if found else f"no {prefix}*"


def _detected(r: Run, prefixes: tuple[str, ...], bound_s: float) -> tuple[bool, str]:
    t0 = r.fired_t
    if t0 is None:
        return False, "fault never fired"
    t = r.first(prefixes, t0)
    if t is None:
        return False, "not detected"
    which = next(x for x in r.reasons(t) if x.startswith(tuple(prefixes)))
    return t - t0 <= bound_s, f"detected in {1e3 * (t - t0):.0f} ms ({which})"


def _telemetry_back(r: Run, outage_s: float) -> tuple[bool, str]:
    t0, last = r.fired_t, (r.result or {}).get("last_state_rx_s")
    if t0 is None or last is None:
        return False, "no telemetry record"
    back = last > t0 + outage_s + 0.05
    restarts, reconnects = r.link.get("telemetry_restarts", 0), r.link.get("reconnects", 0)
    how = f"log blocks re-created x{restarts}" if restarts else "streams resumed"
    if reconnects:
        how = f"reconnected x{reconnects}"
    return back, f"telemetry back ({how})" if back else "telemetry never came back"


# ---- judges ----------------------------------------------------------------------------------
def radio_outage(duration_s: float) -> Judge:
    def judge(r: Run) -> Verdict:
        checks = [_ended(r), _hold_or_land(r, r.fired_t, ("telemetry_stale",)),
                  _telemetry_back(r, duration_s), _not_locked(r),
                  (r.estop is None, "no e-stop" if r.estop is None else f"e-stop {r.estop}")]
        if duration_s >= LOCK_S:
            # The outage itself outlasts the watchdog: the drone is locked whatever we do;
            # we must still have chosen land-in-place and ended the flight.
            checks.append(("LAND_IN_PLACE" in r.phases, "chose land in place"))
            checks.append((r.final_phase in ("LANDED", "STOPPED"), f"final {r.final_phase}"))
        else:
            checks.append(_landed(r))
        return _all(*checks)
    return judge


def lands_anyway(deck: bool) -> Judge:
    def judge(r: Run) -> Verdict:
        return _all(_ended(r), _landed(r, deck), _not_locked(r),
                    (r.estop is None, "no e-stop"))
    return judge


def link_error(r: Run) -> Verdict:
    errors = r.link.get("link_errors", [])
    return _all(_ended(r), (bool(errors), f"cflib link error ({len(errors)})"),
                (r.link.get("reconnects", 0) >= 1, f"reconnects {r.link.get('reconnects', 0)}"),
                _hold_or_land(r, r.fired_t, ("telemetry_stale",)), _landed(r), _not_locked(r))


def beacon_outage(r: Run) -> Verdict:
    return _all(_ended(r), _reason(r, "platform_stale_500ms", r.fired_t),
                _reason(r, "platform_stale_2000ms", r.fired_t),
                ("LAND_IN_PLACE" in r.phases, "landed in place" if "LAND_IN_PLACE" in r.phases
                 else "no land in place"), _landed(r), _not_locked(r))


def glitch(r: Run) -> Verdict:
    t0 = r.fired_t if r.fired_t is not None else 0.0
    gated = [e for e in r.kinds("platform_fix_rejected") if t0 - 0.05 <= e["t_s"] <= t0 + 0.3]
    sent = (r.report.get("beacon") or {}).get("glitched", 0)
    return _all(_ended(r), (sent == 1, f"{sent} glitched fix sent"),
                (bool(gated), f"gated out ({len(gated)} fix rejected)" if gated
                 else "glitch not rejected"), _landed(r, deck=True))


def forged(reason: str) -> Judge:
    def judge(r: Run) -> Verdict:
        rejected = r.bridge.get("rejected", {}).get(reason, 0)
        alarms = [e for e in r.kinds("beacon_rejected") if e.get("reason") == reason]
        sources = {e.get("sysid") for e in r.kinds("beacon_source")}
        stale = [x for x in r.reasons() if x.startswith("platform_stale")]
        return _all(_ended(r), (rejected > 0, f"{rejected} rejected as {reason}"),
                    (bool(alarms), f"{len(alarms)} beacon_rejected alarms"),
                    (sources == {42}, f"source {sorted(s for s in sources if s is not None)}"),
                    (not stale, "feed never stale" if not stale else "feed went stale"),
                    _landed(r, deck=True))
    return judge


def other_system(r: Run) -> Verdict:
    """A second, correctly keyed system: ignored and counted apart, named once, no alarm."""
    ignored = r.bridge.get("ignored", {}).get("other_system", 0)
    named = {e.get("sysid") for e in r.kinds("beacon_other_system")}
    alarms = r.kinds("beacon_rejected")
    sources = {e.get("sysid") for e in r.kinds("beacon_source")}
    return _all(_ended(r), (ignored > 0, f"{ignored} ignored as other_system"),
                (named == {43}, f"other systems named {sorted(s for s in named if s)}"),
                (not alarms, f"{len(alarms)} beacon_rejected alarms"),
                (sources == {42}, f"source {sorted(s for s in sources if s is not None)}"),
                _landed(r, deck=True))


def corrupt_telemetry(prefixes: tuple[str, ...], bound_s: float) -> Judge:
    def judge(r: Run) -> Verdict:
        return _all(_ended(r), _detected(r, prefixes, bound_s),
                    _hold_or_land(r, r.fired_t, prefixes), _landed(r), _not_locked(r))
    return judge


def battery_low(r: Run) -> Verdict:
    return _all(_ended(r), _hold_or_land(r, r.fired_t, ("battery_low", "low_power")),
                ("LAND_IN_PLACE" in r.phases, "landed in place" if "LAND_IN_PLACE" in r.phases
                 else "no land in place"), _landed(r), _not_locked(r))


def upset(r: Run) -> Verdict:
    stops = [e["reason"] for e in r.safety if e["action"] == "STOP"
             and not e["reason"].endswith("_cleared")]
    return _all(_ended(r), (bool(stops), "STOP on " + ",".join(dict.fromkeys(stops))
                            if stops else "no STOP"),
                (r.final_phase == "STOPPED", f"final {r.final_phase}"))


def _kept_running(r: Run, window: dict[str, Any]) -> tuple[bool, str]:
    """The loop ticked on past the compute fault's window (to a terminal phase)."""
    phases = r.summary.get("phases", [])
    start = next((p["t_s"] for p in phases if p["name"] == window["phase"]), None)
    if start is None:
        return False, f"never reached {window['phase']}"
    end = start + window.get("delay_s", 0.0) + window.get("duration_s", 0.0)
    last = phases[-1]["t_s"] if phases else 0.0
    return last > end, f"loop ran {last - end:.1f} s past the fault" if last > end \
        else "loop stopped inside the fault"


def solver_failures(r: Run) -> Verdict:
    failed = r.summary.get("mpc_failed_solves", 0)
    return _all(_ended(r), (failed >= 20, f"{failed} failed solves"),
                _hold_or_land(r, None, ("solver_failures",)),
                _kept_running(r, SOLVER_WINDOW), _landed(r), _not_locked(r))


def overruns(r: Run) -> Verdict:
    streaks = r.kinds("overrun_streak")
    return _all(_ended(r), (bool(streaks), f"{len(streaks)} overrun_streak events, "
                            f"{r.summary.get('overruns', 0)} overruns"),
                _kept_running(r, HOG_WINDOW), _landed(r), _not_locked(r))


def stage_exception(r: Run) -> Verdict:
    exc = r.kinds("stage_exception")
    most = max((int(e.get("in_a_row", 0)) for e in exc), default=0)
    return _all(_ended(r), (bool(exc), f"{len(exc)} stage_exception events (max {most} in a "
                            "row, level hold)"),
                (most < 50, "never stopped for it"), _kept_running(r, RAISE_WINDOW),
                _landed(r), _not_locked(r))


def ctrl_c(phase: str) -> Judge:
    """One Ctrl-C: land in place (airborne) or stop on the ground, never the e-stop."""
    def judge(r: Run) -> Verdict:
        lands = [e for e in r.safety if e["reason"] == "operator_land"]
        estops = [e for e in r.safety if e["action"] == "EMERGENCY_STOP"]
        checks = [_ended(r), (bool(lands), f"operator_land -> {lands[0]['action']}" if lands
                              else "no operator_land"),
                  (not estops and r.estop is None, "no e-stop" if not estops and r.estop is None
                   else f"e-stop {r.estop}")]
        sent = [a for a in r.fired if a["type"] == "signal"]
        checks.append((bool(sent) and sent[0]["phase"] == phase,
                       f"Ctrl-C in {sent[0]['phase']}" if sent else "Ctrl-C never sent"))
        if phase == "PREFLIGHT":
            checks.append(("TAKEOFF" not in r.phases, "never took off"))
            checks.append((r.final_phase == "STOPPED", f"final {r.final_phase}"))
        else:
            checks += [_landed(r), _not_locked(r)]
        return _all(*checks)
    return judge


def ctrl_c_twice(r: Run) -> Verdict:
    """Ctrl-C, then Ctrl-C again while landing in place: the supervisor emergency stop."""
    estops = [e for e in r.safety if e["action"] == "EMERGENCY_STOP"]
    sent = [a for a in r.fired if a["type"] == "signal"]
    return _all(_ended(r), (len(sent) == 2, f"{len(sent)} Ctrl-C sent"),
                ("LAND_IN_PLACE" in r.phases, "landing in place after the first"),
                (bool(estops), "operator_stop -> EMERGENCY_STOP" if estops
                 else "no emergency stop"),
                (r.final_phase == "STOPPED", f"final {r.final_phase}"),
                (r.estop == "supervisor e-stop", f"firmware e-stop {r.estop}"))


def log_intact(r: Run) -> Verdict:
    """Every scenario the ground station survived: its flight log closed cleanly and holds one
    row per tick the loop ran (no data lost to the fault)."""
    from flightctl.flightlog.recorder import open_log

    try:
        log = open_log(r.log_path)
    except Exception as exc:  # any failure to read is the finding
        return False, f"log unreadable: {type(exc).__name__}: {exc}"
    ticks = r.summary.get("ticks")
    ok = log.complete and ticks is not None and len(log.rows) == int(ticks)
    return ok, (f"log complete, {len(log.rows)} rows for {ticks} ticks" if ok else
                f"log {'complete' if log.complete else 'cut short'}, {len(log.rows)} rows for "
                f"{ticks} ticks")


def kill9(r: Run) -> Verdict:
    from flightctl.flightlog.recorder import read_log

    if not r.fired:
        return False, "kill never fired"
    # The watchdog counts from the last setpoint the drone got (the world's record): on a
    # loaded machine that can be a few ticks before the kill itself.
    last_sp = r.report.get("last_setpoint_s")
    hist = r.supervisor_history
    checks: list[tuple[bool, str]] = [(r.returncode == -9, f"station exit {r.returncode}")]
    if last_sp is None:
        checks.append((False, "no setpoint record"))
    else:
        lvl = next((t for t, s in hist if s == "WARNING_LEVEL_OUT" and t >= last_sp), None)
        lock = next((t for t, s in hist if s in ("EXCEPT_FREE_FALL", "LOCKED")
                     and t >= last_sp), None)
        checks.append((lvl is not None and abs(lvl - last_sp - LEVEL_OUT_S) <= WATCHDOG_TOL_S,
                       f"levels {lvl - last_sp:.2f} s after the last setpoint" if lvl is not None
                       else "no level-out"))
        checks.append((lock is not None and abs(lock - last_sp - LOCK_S) <= WATCHDOG_TOL_S,
                       f"stops (lock) at {lock - last_sp:.2f} s" if lock is not None
                       else "no lock"))
    try:
        _, cols = read_log(r.log_path)
        t = cols.get("t")
        last = float(t[-1]) if t is not None and len(t) else float("nan")
        kill_t = float(r.fired[0]["t_s"])
        checks.append((last >= kill_t - KILL_LOG_BOUND_S,
                       f"log readable, {len(t) if t is not None else 0} rows, last "
                       f"{1e3 * (kill_t - last):.0f} ms before the kill"))
    except Exception as exc:  # any failure to read is the finding
        checks.append((False, f"log unreadable: {type(exc).__name__}: {exc}"))
    return _all(*checks)


# ---- the table -------------------------------------------------------------------------------
A, D = "APPROACH", "DESCEND"
SOLVER_WINDOW = {"phase": A, "delay_s": 0.3, "duration_s": 0.5}
HOG_WINDOW = {"phase": A, "delay_s": 0.3, "duration_s": 1.0}
RAISE_WINDOW = {"phase": A, "delay_s": 0.3, "duration_s": 0.3}
OUTAGE = "hold or land in place; telemetry back; never locked by us; lands"
OUTAGE_LONG = ("hold, land in place; telemetry back; the firmware locks only for the outage "
               "itself (>= 2 s without setpoints); the flight ends")


def _outages() -> list[Scenario]:
    out = []
    for phase, delay, tag in ((A, 0.3, "approach"), (D, 0.0, "descent")):
        for dur in (0.3, 1.0, 3.0):
            out.append(Scenario(
                f"radio_outage_{dur:g}s_{tag}", "radio",
                OUTAGE_LONG if dur >= LOCK_S else OUTAGE, radio_outage(dur),
                actions=(sitl(phase, "outage", delay, dur),)))
    return out


def _ctrl_c() -> list[Scenario]:
    out = []
    for phase, delay, world, pre in (
            ("PREFLIGHT", 0.3, ("--fault", "beacon_outage:0:12"), ()),
            ("TAKEOFF", 0.2, (), ()), (A, 0.5, (), ()), (D, 0.1, (), ()),
            ("TOUCHDOWN", 0.0, (), ()),
            ("LAND_IN_PLACE", 0.3, (), (sitl(A, "battery_sag", 0.3, 0.0, 3.1),))):
        out.append(Scenario(
            f"ctrl_c_{phase.lower()}", "operator",
            "Ctrl-C -> stop on the ground, never takes off; no e-stop" if phase == "PREFLIGHT"
            else "Ctrl-C -> land in place (README: the first Ctrl-C lands), lands; no e-stop",
            ctrl_c(phase), world_args=world, actions=(*pre, sig(phase, "SIGINT", delay))))
    out.append(Scenario(
        "ctrl_c_twice", "operator",
        "Ctrl-C in APPROACH lands in place; Ctrl-C again -> supervisor emergency stop, STOPPED",
        ctrl_c_twice, actions=(sig(A, "SIGINT", 0.5), sig("LAND_IN_PLACE", "SIGINT", 0.2))))
    return out


SCENARIOS: tuple[Scenario, ...] = (
    *_outages(),
    Scenario("radio_loss_20pct", "radio", "lands (deck or in place), never locked",
             lands_anyway(deck=False), world_args=("--loss", "0.2")),
    Scenario("radio_latency_spikes_50ms", "radio",
             "lands (deck or in place), never locked", lands_anyway(deck=False),
             actions=(sitl(A, "latency", 0.3, 0.5, 50.0), sitl(A, "latency", 1.5, 0.5, 50.0),
                      sitl(D, "latency", 0.0, 0.3, 50.0))),
    Scenario("radio_cflib_link_error", "radio",
             "cflib reports the link lost; reconnect; hold or land in place; lands; never "
             "locked", link_error, actions=(sitl(A, "link_error", 0.5, 0.05),)),
    Scenario("beacon_outage_3s", "beacon", "hold (500 ms), then land in place (2 s); lands",
             beacon_outage, actions=(sitl(A, "beacon_outage", 0.3, 3.0),)),
    Scenario("beacon_glitch_5m", "beacon", "the 5 m fix gated out; lands on the deck", glitch,
             actions=(sitl(A, "beacon_glitch", 0.3, 0.0, 5.0),)),
    *(Scenario(f"beacon_{mode}", "beacon",
               f"rejected ({reason}) and counted, alarm raised, flight unaffected: lands on "
               "the deck", forged(reason),
               actions=(sitl(A, "beacon_rogue", 0.0, 6.0, mode),))
      for mode, reason in (("unsigned", "unsigned"), ("wrong_key", "bad_signature"),
                           ("replay", "replay"), ("future", "bad_signature"))),
    Scenario("beacon_second_sysid", "beacon",
             "the other system ignored and counted apart (other_system), named once, no "
             "alarm; lands on the deck", other_system, actions=(sitl(A, "beacon_rogue", 0.0, 6.0,
                                                   "other_sysid"),)),
    Scenario("telemetry_nan", "telemetry",
             "detected within 100 ms, hold then land in place; lands",
             corrupt_telemetry(("telemetry_nonfinite", "telemetry_frozen"), DETECT_S),
             actions=(sitl(A, "telemetry_nan", 0.3, 0.5),)),
    Scenario("telemetry_inf", "telemetry",
             "detected within 100 ms, hold then land in place; lands",
             corrupt_telemetry(("telemetry_nonfinite", "telemetry_frozen"), DETECT_S),
             actions=(sitl(A, "telemetry_inf", 0.3, 0.5),)),
    Scenario("telemetry_frozen", "telemetry",
             "detected within 100 ms, hold then land in place; lands",
             corrupt_telemetry(("telemetry_frozen",), DETECT_S),
             actions=(sitl(A, "telemetry_frozen", 0.3, 0.5),)),
    Scenario("battery_low", "telemetry", "battery low -> land in place now; lands",
             battery_low, actions=(sitl(A, "battery_sag", 0.3, 0.0, 3.1),)),
    Scenario("tumble", "telemetry", "tumbled/crashed -> STOP (motors cut), STOPPED", upset,
             actions=(sitl(A, "tumble", 0.5, 1.0),)),
    Scenario("crash_flag", "telemetry", "crashed -> STOP (motors cut), STOPPED", upset,
             actions=(sitl(A, "crash", 0.5),)),
    Scenario("compute_solver_failures", "compute",
             "MPC fallback, hold (3) then land in place (20); logged; loop keeps running; "
             "lands", solver_failures,
             compute={"solver_fail": SOLVER_WINDOW}),
    Scenario("compute_overrun_streak", "compute",
             "15 ms CPU hog per tick for 1 s: overruns logged (overrun_streak), no catch-up "
             "burst, loop keeps running; lands", overruns,
             compute={"hog": HOG_WINDOW, "hog_ms": 15.0}),
    Scenario("compute_stage_exception", "compute",
             "exception in a stage for 0.3 s: logged, level hold, loop keeps running; lands",
             stage_exception,
             compute={"raise_in_stage": RAISE_WINDOW}),
    *_ctrl_c(),
    Scenario("kill_9_ground_station", "operator",
             "SITL drone levels at 0.5 s and stops (lock) at 2 s like the firmware; the log is "
             "readable up to the kill", kill9, actions=(sig(A, "SIGKILL", 0.5),),
             settle_s=3.0),
)
"""Every scenario, in the order the table prints them."""


def by_name(names: list[str] | None) -> list[Scenario]:
    """The scenarios named (all when ``names`` is empty); unknown names raise KeyError."""
    if not names:
        return list(SCENARIOS)
    known = {s.name: s for s in SCENARIOS}
    missing = [n for n in names if n not in known]
    if missing:
        raise KeyError(f"unknown scenario(s) {', '.join(missing)}; known: "
                       + ", ".join(known))
    return [known[n] for n in names]
