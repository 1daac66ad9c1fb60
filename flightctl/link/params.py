"""Pull, push, diff and verify param files against a connected cflib ``Crazyflie``.

Semantics (what ``flightctl params`` does):

- **pull** writes the persistent state (is_stored, default, stored value) of *every* persistent
  parameter in the vehicle's TOC, in cflib's format through cflib's ``ParamFileManager.write``
  (``stored_only`` keeps only the stored ones). An existing file is replaced, never merged: the
  file is a snapshot of the vehicle. Floats are written as the shortest decimal the firmware's
  float32 holds (0.1, not 0.10000000149011612).
- **push** checks the whole file against the TOC first (nothing is written if any entry is
  wrong), then for each entry with ``is_stored: true`` sets the value and stores it
  (persistent_store), and for ``is_stored: false`` clears the stored value and sets the
  vehicle's default, so the running value equals what the vehicle boots with. Each value is
  read back; a value the vehicle did not take is an error.
- **compare** (diff and verify) checks, per file entry: ``is_stored``; the stored value when
  both are stored; the default when the file relies on it (not stored); and the value the
  vehicle runs with *now* against the value the file means it to run with (stored, else
  default), which catches a param set since boot without being stored. It also lists
  persistent params stored on the vehicle but absent from the file (``include_unlisted``),
  because the file is meant to be the whole truth. Floats compare as float32.

cflib's ``ParamFileHelper.store_params_from_file`` is not used for push: it waits for each
reply without a timeout, prints to stdout, and sets ``stored_value`` (None) for entries with
``is_stored: false``. cflib matches persistent-state replies by command only, so requests go
one at a time.
"""

from __future__ import annotations

import os
import tempfile
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from cflib.crazyflie import Crazyflie
from cflib.crazyflie.param import ParamTocElement, PersistentParamState
from cflib.localization.param_io import ParamFileManager

from flightctl.link.crazyflie import LinkError
from flightctl.params.file import (
    CTYPES,
    Number,
    ParamFile,
    ParamSpec,
    check_against_toc,
    load_param_file,
    same_value,
    tidy_value,
)

REQUEST_TIMEOUT_S = 2.0
"""Longest wait for one parameter reply [s] (a radio round trip is a few ms)."""


class ParamLinkError(LinkError):
    """The vehicle did not answer a parameter request in time, or refused it."""


@dataclass(frozen=True)
class Difference:
    """One way the vehicle differs from a file. ``field`` is ``is_stored``, ``stored_value``,
    ``default_value``, ``value`` (the running value) or ``unlisted`` (stored on the vehicle,
    absent from the file; ``vehicle`` is then its stored value)."""

    name: str
    field: str
    file: object
    vehicle: object

    def describe(self) -> str:
        """One line for ``verify`` and ``verify_params``."""
        if self.field == "unlisted":
            return f"{self.name}: stored on the vehicle ({self.vehicle}) but not in the file"
        if self.field == "value":
            return (f"{self.name}: the vehicle runs with {self.vehicle}, the file expects "
                    f"{self.file}")
        return (f"{self.name}.{self.field}: {show_value(self.file)} in the file, "
                f"{show_value(self.vehicle)} on the vehicle")


def show_value(value: object) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    return "null" if value is None else str(value)


# ---- requests -------------------------------------------------------------------------------
def toc_specs(cf: Crazyflie) -> dict[str, ParamSpec]:
    """{group.name: ParamSpec} from the connected vehicle's parameter TOC."""
    out: dict[str, ParamSpec] = {}
    for group, elements in cf.param.toc.toc.items():
        for name, element in elements.items():
            out[f"{group}.{name}"] = ParamSpec(element.ctype, element.is_persistent(),
                                               element.access == ParamTocElement.RO_ACCESS)
    return out


def _wait(start: Callable[[Callable[..., None]], None], what: str,
          timeout_s: float) -> tuple[object, ...]:
    """Start a cflib request whose callback gets the reply; wait for it."""
    replies: list[tuple[object, ...]] = []
    done = threading.Event()

    def callback(*args: object) -> None:
        replies.append(args)
        done.set()

    start(callback)
    if not done.wait(timeout_s):
        raise ParamLinkError(f"no answer to {what} within {timeout_s:.1f} s")
    return replies[0]


def read_state(cf: Crazyflie, name: str,
               timeout_s: float = REQUEST_TIMEOUT_S) -> PersistentParamState:
    """The persistent state (is_stored, default_value, stored_value) of one parameter."""
    _, state = _wait(lambda cb: cf.param.persistent_get_state(name, cb),
                     f"the persistent-state request for {name}", timeout_s)
    if not isinstance(state, PersistentParamState):
        raise ParamLinkError(f"{name}: the vehicle reports no persistent state")
    return state


def read_value(cf: Crazyflie, name: str, ctype: str,
               timeout_s: float = REQUEST_TIMEOUT_S) -> Number:
    """The value the vehicle runs with now, read afresh (not cflib's value from connect)."""
    group, short = name.split(".")
    replies: list[str] = []
    done = threading.Event()

    def callback(_name: str, value: str) -> None:
        replies.append(value)
        done.set()

    cf.param.add_update_callback(group=group, name=short, cb=callback)
    try:
        cf.param.request_param_update(name)
        if not done.wait(timeout_s):
            raise ParamLinkError(f"no answer to the read of {name} within {timeout_s:.1f} s")
    finally:
        cf.param.remove_update_callback(group=group, name=short, cb=callback)
    text = replies[0]
    return int(text) if CTYPES[ctype][1] else float(text)


def _confirm(request: Callable[[str, Callable[..., None]], None], name: str, what: str,
             timeout_s: float) -> None:
    """Send ``request(name, callback)`` (persistent store or clear) and require success."""
    _, ok = _wait(lambda cb: request(name, cb), f"the {what} of {name}", timeout_s)
    if not ok:
        raise ParamLinkError(f"{name}: the vehicle refused the {what}")


# ---- operations -----------------------------------------------------------------------------
def pull(cf: Crazyflie, path: str | Path, stored_only: bool = False,
         timeout_s: float = REQUEST_TIMEOUT_S) -> dict[str, PersistentParamState]:
    """Write the persistent state of the vehicle's persistent params to ``path``."""
    specs = toc_specs(cf)
    states: dict[str, PersistentParamState] = {}
    for name in sorted(n for n, s in specs.items() if s.persistent):
        ctype = specs[name].ctype
        st = read_state(cf, name, timeout_s)
        if stored_only and not st.is_stored:
            continue
        stored = tidy_value(ctype, st.stored_value) if st.is_stored else None
        states[name] = PersistentParamState(bool(st.is_stored),
                                            tidy_value(ctype, st.default_value), stored)
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", dir=target.parent)
    os.close(fd)
    try:
        ParamFileManager.write(tmp, states)
        load_param_file(tmp)  # what we write, we read back
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return states


def push(cf: Crazyflie, pf: ParamFile, timeout_s: float = REQUEST_TIMEOUT_S) -> list[str]:
    """Set and store (or clear) every entry of ``pf``; returns one line per entry."""
    specs = toc_specs(cf)
    check_against_toc(pf, specs)
    done: list[str] = []
    for name, entry in pf.entries.items():
        ctype = specs[name].ctype
        if entry.is_stored:
            want = entry.expected_value
            cf.param.set_value(name, want)  # cflib's param queue sends the store after it
            _confirm(cf.param.persistent_store, name, "persistent store", timeout_s)
            line = f"{name} = {tidy_value(ctype, want)} (stored)"
        else:
            _confirm(cf.param.persistent_clear, name, "persistent clear", timeout_s)
            want = read_state(cf, name, timeout_s).default_value
            cf.param.set_value(name, want)
            line = f"{name} = {tidy_value(ctype, want)} (not stored: the vehicle's default)"
        got = read_value(cf, name, ctype, timeout_s)
        if not same_value(ctype, got, want):
            raise ParamLinkError(f"{name}: the vehicle kept {got} after being sent "
                                 f"{tidy_value(ctype, want)}")
        done.append(line)
    return done


def compare(cf: Crazyflie, pf: ParamFile, include_unlisted: bool = True,
            timeout_s: float = REQUEST_TIMEOUT_S) -> list[Difference]:
    """Every way the vehicle differs from ``pf`` (empty when it matches)."""
    specs = toc_specs(cf)
    check_against_toc(pf, specs)
    out: list[Difference] = []
    for name, entry in pf.entries.items():
        ctype = specs[name].ctype
        st = read_state(cf, name, timeout_s)

        def tidy(v: Number, c: str = ctype) -> Number:
            return tidy_value(c, v)

        if entry.is_stored != bool(st.is_stored):
            vehicle = tidy(st.stored_value) if st.is_stored else None
            out.append(Difference(name, "is_stored", entry.is_stored, bool(st.is_stored)))
            if vehicle is not None:
                out.append(Difference(name, "stored_value", None, vehicle))
        elif entry.stored_value is not None and not same_value(ctype, entry.stored_value,
                                                               st.stored_value):
            out.append(Difference(name, "stored_value", tidy(entry.stored_value),
                                  tidy(st.stored_value)))
        if not entry.is_stored and not same_value(ctype, entry.default_value, st.default_value):
            out.append(Difference(name, "default_value", tidy(entry.default_value),
                                  tidy(st.default_value)))
        now = read_value(cf, name, ctype, timeout_s)
        if not same_value(ctype, now, entry.expected_value):
            out.append(Difference(name, "value", tidy(entry.expected_value), tidy(now)))
    if include_unlisted:
        for name in sorted(n for n, s in specs.items() if s.persistent and n not in pf.entries):
            st = read_state(cf, name, timeout_s)
            if st.is_stored:
                out.append(Difference(name, "unlisted", None,
                                      tidy_value(specs[name].ctype, st.stored_value)))
    return out


def verify_params(cf: Crazyflie, path: str | Path, include_unlisted: bool = True,
                  timeout_s: float = REQUEST_TIMEOUT_S) -> list[str]:
    """Mismatch descriptions between the param file at ``path`` and the connected vehicle
    (empty: verified). Raises ``ParamFileError`` (a ``ConfigError``) for a bad file and
    ``ParamLinkError`` (a ``LinkError``) when the vehicle does not answer."""
    return [d.describe() for d in compare(cf, load_param_file(path), include_unlisted,
                                          timeout_s)]
