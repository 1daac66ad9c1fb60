"""Fuzzing the file loaders: vehicle TOML (``load_vehicle``: ``schema.read_toml`` and
``schema.validate``), firmware params YAML (``load_param_file`` and the check against the
SITL's parameter table), platform paths (CSV and GPX, ``sim.paths.make_path``).

Inputs: random text and bytes, and structured mutations of a valid file (a key or section
renamed, a value replaced by a wrong type, NaN/inf, huge numbers, a line deleted or duplicated,
truncated, random bytes spliced in). Property: the loader returns, or raises ``ConfigError``
(``ParamFileError`` is one) whose single-line message starts with the file name and names the
offending key or line; never another exception type, never a hang.
"""

from __future__ import annotations

import atexit
import copy
import math
import re
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import example, given
from hypothesis import strategies as st

from flightctl.errors import ConfigError
from flightctl.fly import DEFAULT_PARAMS
from flightctl.vehicle import load_vehicle
from sim.paramfile import read_stored_params
from sim.paths import make_path
from tests.fuzz.support import FUZZ, time_limit

pytestmark = pytest.mark.slow   # a search of thousands of cases: make test, not test-fast

REPO = Path(__file__).resolve().parents[2]
WORK = Path(tempfile.mkdtemp(prefix="flightctl-fuzz-"))
atexit.register(shutil.rmtree, WORK, ignore_errors=True)




def check_loader(load: Callable[[Path], Any], name: str, content: bytes,
                 names: tuple[str, ...] = ()) -> str | None:
    """Write ``content`` to ``name`` and load it: success returns None; a ConfigError must
    name the file (and one of ``names`` when given) in one line and is returned; any other
    exception propagates and fails the example."""
    path = WORK / name
    path.write_bytes(content)
    try:
        with time_limit(5.0, f"loading {name}"):
            load(path)
    except ConfigError as exc:
        msg = str(exc)
        assert msg.startswith(str(path)), f"error does not name the file: {msg!r}"
        assert "\n" not in msg.strip(), f"error is not one line: {msg!r}"
        if names:
            assert any(n in msg for n in names), f"error names none of {names}: {msg!r}"
        return msg
    return None


# ---- shared value strategies ---------------------------------------------------------------
HUGE_INT = 10 ** 400
nasty_numbers = st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, -0.0,
                                 0, -1, HUGE_INT, -HUGE_INT, 2 ** 63, 2 ** 64, -(2 ** 63) - 1])
junk_text = st.text(st.characters(codec="utf-8"), max_size=30)
random_bytes = st.binary(max_size=600)
random_text = st.text(max_size=400).map(lambda s: s.encode("utf-8", "surrogatepass"))


# ---- vehicle TOML ---------------------------------------------------------------------------
VEHICLE = (REPO / "flightctl" / "data" / "crazyflie2.toml").read_text()
VEHICLE_LINES = VEHICLE.splitlines()
KEY_LINES = []   # (line index, section, key)
_section = ""
for _i, _line in enumerate(VEHICLE_LINES):
    if m := re.match(r"\[(\w+)\]", _line):
        _section = m.group(1)
    elif m := re.match(r"(\w+) = ", _line):
        KEY_LINES.append((_i, _section, m.group(1)))
SECTION_LINES = [i for i, ln in enumerate(VEHICLE_LINES) if ln.startswith("[")]
CROSS_FIELD = ("motors.command_min", "vehicle.mass_kg")   # checks between keys name a key

toml_values = st.one_of(
    st.sampled_from(['"x"', "true", "false", "[]", "[1, 2, 3]", "[true, 1]", "{a = 1}",
                     "1979-05-27", "07:32:00", "1979-05-27T07:32:00Z", "nan", "+inf", "-inf",
                     "1e400", "-1e400", "0", "-0.0", "0x7fffffffffffffff", "9" * 40,
                     "-" + "9" * 400, '""', "[[1], [2]]", "[nan, inf, 0.0]", "1e-400"]),
    st.integers(-(10 ** 30), 10 ** 30).map(str),
    st.floats().map(lambda v: repr(v).replace("inf", "inf")),
    junk_text.map(lambda s: s.replace("\n", " ")),
)


def _cut_or_spliced(draw: st.DrawFn, data: bytes, how: str, max_insert: int) -> bytes:
    """``data`` cut at a drawn point ("truncate"), else with 1..``max_insert`` drawn bytes
    spliced in at a drawn point."""
    if how == "truncate":
        return data[:draw(st.integers(0, len(data) - 1))]
    at = draw(st.integers(0, len(data)))
    return data[:at] + draw(st.binary(min_size=1, max_size=max_insert)) + data[at:]


@st.composite
def vehicle_mutation(draw: st.DrawFn) -> tuple[bytes, tuple[str, ...]]:
    """A mutated vehicle file and the names its error may cite."""
    lines = list(VEHICLE_LINES)
    how = draw(st.sampled_from(["value", "rename_key", "rename_section", "delete", "duplicate",
                                "truncate", "splice", "nest"]))
    line_hint = ("line ",)
    if how in ("value", "rename_key", "delete"):
        i, section, key = draw(st.sampled_from(KEY_LINES))
        names = (f"{section}.{key}", *CROSS_FIELD, *line_hint)
        if how == "value":
            lines[i] = f"{key} = {draw(toml_values)}"
        elif how == "rename_key":
            new = draw(st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,12}", fullmatch=True))
            lines[i] = f"{new} = {lines[i].split(' = ', 1)[1]}"
            names = (f"{section}.{new}", f"{section}.{key}", *CROSS_FIELD, *line_hint)
        else:
            del lines[i]
        return ("\n".join(lines) + "\n").encode(), names
    if how == "rename_section":
        i = draw(st.sampled_from(SECTION_LINES))
        new = draw(st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,12}", fullmatch=True))
        old = lines[i].strip("[]")
        lines[i] = f"[{new}]"
        return ("\n".join(lines) + "\n").encode(), (f"[{new}]", f"{new}.", f"{old}.",
                                                     *line_hint)
    if how == "duplicate":
        i = draw(st.integers(0, len(lines) - 1))
        lines.insert(i, lines[i])
        return ("\n".join(lines) + "\n").encode(), ()
    if how == "nest":                    # deeply nested arrays / inline tables
        depth = draw(st.integers(1, 3000))
        i, section, key = draw(st.sampled_from(KEY_LINES))
        opener, closer = draw(st.sampled_from([("[", "]"), ("{a = ", "}")]))
        lines[i] = f"{key} = {opener * depth}1{closer * depth}"
        return ("\n".join(lines) + "\n").encode(), (f"{section}.{key}", "nested too deeply",
                                                     *line_hint)
    return _cut_or_spliced(draw, VEHICLE.encode(), how, 20), ()


@FUZZ
@given(random_bytes | random_text)
@example(b"\xff\xfe")                                      # not UTF-8
@example(b"a = " + b"[" * 2000 + b"]" * 2000)              # nesting deeper than the stack
def test_vehicle_loader_random_input(content: bytes) -> None:
    check_loader(load_vehicle, "vehicle.toml", content)


@FUZZ
@given(vehicle_mutation())
@example((VEHICLE.replace("pwm_max = 65535", "pwm_max = " + "9" * 400).encode(),
          ("motors.pwm_max",)))                            # an integer too large for a float
@example((VEHICLE.replace("mass_kg = 0.028", "mass_kg = " + "9" * 400).encode(),
          ("vehicle.mass_kg",)))
@example((VEHICLE.replace("mass_kg = 0.028", "mass_kg = " + "[" * 3000 + "]" * 3000).encode(),
          ("nested too deeply",)))
@example((VEHICLE.replace("mass_kg = 0.028", "mass_kg = " + "9" * 5000).encode(),
          ("4300",)))                                      # over Python's int-string limit
def test_vehicle_loader_mutated_file(mutation: tuple[bytes, tuple[str, ...]]) -> None:
    content, names = mutation
    check_loader(load_vehicle, "vehicle.toml", content, names)


# ---- firmware params YAML -------------------------------------------------------------------
PARAMS_DOC = yaml.safe_load((DEFAULT_PARAMS).read_text())
PARAMS_TEXT = yaml.safe_dump(PARAMS_DOC).encode()
ENTRY_NAMES = sorted(PARAMS_DOC["params"])
DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)   # libyaml: faster

yaml_values = st.one_of(
    nasty_numbers, st.booleans(), st.none(), junk_text, st.floats(),
    st.integers(-(2 ** 70), 2 ** 70),
    st.lists(st.integers(), max_size=3), st.dictionaries(junk_text, st.integers(), max_size=2))


@st.composite
def params_mutation(draw: st.DrawFn) -> tuple[bytes, tuple[str, ...]]:
    doc = copy.deepcopy(PARAMS_DOC)
    how = draw(st.sampled_from(["value", "rename_entry", "rename_key", "delete_key",
                                "add_key", "top", "entry_value", "truncate", "splice",
                                "nest"]))
    name = draw(st.sampled_from(ENTRY_NAMES))
    entry = doc["params"][name]
    names: tuple[str, ...] = (f"params.{name}", "line ")
    if how == "value":
        key = draw(st.sampled_from(sorted(entry)))
        entry[key] = draw(yaml_values)
    elif how == "rename_entry":
        new = draw(junk_text | st.sampled_from(["a.b.c", "nogroup", ".x", "pid_rate.nope",
                                                "pid_rate.roll_kq"]) | st.integers())
        doc["params"][new] = doc["params"].pop(name)
        names = (f"params.{new}", f"params key {new!r}", "line ")
    elif how == "rename_key":
        key = draw(st.sampled_from(sorted(entry)))
        entry[draw(junk_text)] = entry.pop(key)
    elif how == "delete_key":
        del entry[draw(st.sampled_from(sorted(entry)))]
    elif how == "add_key":
        entry[draw(junk_text)] = draw(yaml_values)
    elif how == "entry_value":
        doc["params"][name] = draw(yaml_values)
    elif how == "top":
        key = draw(st.sampled_from(["type", "version", "params"]))
        doc[key] = draw(yaml_values)
        names = (key, "line ")
    elif how == "nest":
        depth = draw(st.integers(1, 500))   # ~1 s per file beyond: an @example covers it
        text = PARAMS_TEXT.decode().replace("default_value: 6.0",
                                            "default_value: " + "[" * depth + "]" * depth, 1)
        return text.encode(), ("params.", "line ", "nested too deeply")
    if how in ("truncate", "splice"):
        return _cut_or_spliced(draw, PARAMS_TEXT, how, 20), ()
    return yaml.dump(doc, Dumper=DUMPER, allow_unicode=True).encode(), names


@FUZZ
@given(random_bytes | random_text)
@example(b"\xff\xfe")
@example(b"[" * 5000 + b"]" * 5000)                         # nesting deeper than the stack
@example(b"a: &a [1, 2]\nb: &b [*a, *a, *a]\nc: [*b, *b, *b]\n")
def test_params_loader_random_input(content: bytes) -> None:
    check_loader(read_stored_params, "params.yaml", content)


@FUZZ
@given(params_mutation())
@example((PARAMS_TEXT.replace(b"default_value: 1\n", b"default_value: " + b"9" * 400 + b"\n", 1),
          ("params.",)))                                    # an integer too large for a float
@example((PARAMS_TEXT.replace(b"default_value: 1\n", b"default_value: " + b"9" * 5000 + b"\n", 1),
          ("4300",)))                                       # over Python's int-string limit
@example((PARAMS_TEXT.replace(b"default_value: 1\n", b"default_value: " + b"[" * 3000 + b"\n", 1),
          ("nested too deeply",)))
def test_params_loader_mutated_file(mutation: tuple[bytes, tuple[str, ...]]) -> None:
    content, names = mutation
    check_loader(read_stored_params, "params.yaml", content, names)


# ---- platform paths: CSV --------------------------------------------------------------------
CSV_TEXT = "t,x,y,z\n" + "".join(f"{0.5 * i},{0.1 * i},{0.01 * i * i},0.0\n" for i in range(8))
CSV_LINES = CSV_TEXT.splitlines()
csv_cells = st.one_of(
    st.sampled_from(["nan", "inf", "-inf", "1e400", "9" * 400, "", " ", "abc", "1,2", '"',
                     '"1"', "0x10", "1_0", "\0", "١٢", "-0"]),
    st.floats().map(repr), junk_text)
LINE_NAMES = ("line ", "sample ", "header", "column", "samples", "empty file", "UTF-8")


def load_path(path: Path) -> Any:
    """``make_path`` on a CSV or GPX file; a path that loads must give finite motion."""
    p = make_path(path_file=path)
    for t in np.linspace(-1.0, p.t_end + 1.0, 25):
        s = p.sample(float(t))
        assert np.isfinite(np.r_[s.pos, s.vel, s.acc]).all(), f"non-finite motion at t = {t}"
    return p


@st.composite
def csv_mutation(draw: st.DrawFn) -> tuple[bytes, tuple[str, ...]]:
    lines = [ln.split(",") for ln in CSV_LINES]
    how = draw(st.sampled_from(["cell", "drop_cell", "add_cell", "header", "delete_line",
                                "duplicate_line", "swap_lines", "truncate", "splice",
                                "big_field"]))
    i = draw(st.integers(1, len(lines) - 1))
    if how == "cell":
        lines[i][draw(st.integers(0, 3))] = draw(csv_cells)
    elif how == "drop_cell":
        del lines[i][draw(st.integers(0, len(lines[i]) - 1))]
    elif how == "add_cell":
        lines[i].append(draw(csv_cells))
    elif how == "header":
        lines[0][draw(st.integers(0, 3))] = draw(csv_cells)
    elif how == "delete_line":
        del lines[draw(st.integers(0, len(lines) - 1))]
    elif how == "duplicate_line":
        lines.insert(i, list(lines[i]))
    elif how == "swap_lines":
        j = draw(st.integers(1, len(lines) - 1))
        lines[i], lines[j] = lines[j], lines[i]
    elif how == "big_field":                # beyond the csv module's field size limit
        lines[i][0] = '"' + "1" * draw(st.integers(131_000, 140_000)) + '"'
    text = "\n".join(",".join(c for c in ln) for ln in lines) + "\n"
    data = text.encode("utf-8", "surrogatepass")
    if how in ("truncate", "splice"):
        data = _cut_or_spliced(draw, data, how, 12)
    return data, LINE_NAMES


@FUZZ
@given(random_bytes | random_text | st.binary(max_size=60).map(lambda b: b"t,x,y\n" + b))
@example(b"t,x,y\n\xff,0,0\n")                              # not UTF-8
@example(b't,x,y\n"' + b"1" * 140_000 + b'",0,0\n')        # a field over the csv limit
def test_csv_path_loader_random_input(content: bytes) -> None:
    check_loader(load_path, "path.csv", content)


@FUZZ
@given(csv_mutation())
@example((b"t,x,y\n-4503599627370495,0,0\n1,0,0\n1.5,0,0\n", LINE_NAMES))  # steps round away
@example((b"t,x,y\n0,6e307,0\n0.5,0,0\n1,0,0\n", LINE_NAMES))   # PCHIP slopes overflow
@example((b"t,x,y\n0,0,0\n1e-300,1,0\n1,2,0\n", LINE_NAMES))    # velocity overflows
@example((b"t,x,y\n0,1e308,0\n1,-1e308,0\n", LINE_NAMES))        # difference overflows
def test_csv_path_loader_mutated_file(mutation: tuple[bytes, tuple[str, ...]]) -> None:
    content, names = mutation
    check_loader(load_path, "path.csv", content, names)


# ---- platform paths: GPX --------------------------------------------------------------------
def gpx_point(lat: str, lon: str, time: str | None, ele: str = "211.0") -> str:
    t = f"<time>{time}</time>" if time is not None else ""
    return f'<trkpt lat="{lat}" lon="{lon}"><ele>{ele}</ele>{t}</trkpt>'


GPX_POINTS = [(f"{45.2735 + 1e-5 * i:.7f}", f"{13.7142 + 2e-5 * i:.7f}",
               f"2020-12-18T06:16:{10 + i:02d}Z") for i in range(6)]


def gpx_text(points: list[str]) -> str:
    return ('<?xml version="1.0" encoding="UTF-8"?><gpx xmlns="http://www.topografix.com/GPX/1/1" '
            'version="1.1" creator="fuzz"><trk><name>t</name><trkseg>' + "".join(points) +
            "</trkseg></trk></gpx>")


gpx_values = st.one_of(
    st.sampled_from(["nan", "inf", "-inf", "1e400", "9" * 400, "", "abc", "91", "-181", "&amp;",
                     "1,5", "0x10"]),
    st.floats().map(repr), junk_text.map(lambda s: s.replace("<", "").replace('"', "")))
gpx_times = st.one_of(
    st.none(),
    st.sampled_from(["2020-12-18T06:16:30", "2020-12-18T06:16:30+02:00", "2020-12-18",
                     "garbage", "", "2020-13-45T99:99:99Z", "1900-01-01T00:00:00Z",
                     "9999-12-31T23:59:59Z", "2020-12-18T06:16:10Z", "2020-12-18T06:16:30.5Z"]),
    junk_text.map(lambda s: s.replace("<", "")))


@st.composite
def gpx_mutation(draw: st.DrawFn) -> tuple[bytes, tuple[str, ...]]:
    pts = [list(p) for p in GPX_POINTS]
    how = draw(st.sampled_from(["lat", "lon", "time", "ele", "delete", "truncate", "splice",
                                "entity"]))
    i = draw(st.integers(0, len(pts) - 1))
    ele = "211.0"
    if how in ("lat", "lon"):
        pts[i][0 if how == "lat" else 1] = draw(gpx_values)
    elif how == "time":
        pts[i][2] = draw(gpx_times)
    elif how == "ele":
        ele = draw(gpx_values)
    elif how == "delete":
        for _ in range(draw(st.integers(1, len(pts)))):
            pts.pop(draw(st.integers(0, len(pts) - 1)))
    text = gpx_text([gpx_point(*p, ele=ele if k == i else "211.0") for k, p in enumerate(pts)])
    if how == "entity":                   # an entity expansion bomb (billion laughs)
        bomb = ('<!DOCTYPE gpx [<!ENTITY a "aaaaaaaaaa">' + "".join(
            f'<!ENTITY {chr(98 + k)} "{("&" + chr(97 + k) + ";") * 10}">' for k in range(8)) +
            "]>")
        text = text.replace("?><gpx", "?>" + bomb + "<gpx").replace("<name>t</name>",
                                                                     "<name>&i;</name>")
    data = text.encode("utf-8", "surrogatepass")
    if how in ("truncate", "splice"):
        data = _cut_or_spliced(draw, data, how, 12)
    return data, ()


@FUZZ
@given(random_bytes | random_text | st.binary(max_size=80).map(
    lambda b: b'<?xml version="1.0"?><gpx version="1.1"><trk><trkseg>' + b))
@example(b"\xff\xfe<gpx/>")
def test_gpx_path_loader_random_input(content: bytes) -> None:
    check_loader(load_path, "path.gpx", content)


@FUZZ
@given(gpx_mutation())
@example((gpx_text([gpx_point("45.0", "13.0", "2020-12-18T06:16:10Z"),
                    gpx_point("45.0", "13.1", "2020-12-18T06:16:20")]).encode(),
          ("UTC offsets",)))                               # aware and naive times mixed
@example((gpx_text([gpx_point("inf", "13.0", "2020-12-18T06:16:10Z"),
                    gpx_point("45.0", "13.1", "2020-12-18T06:16:20Z")]).encode(),
          ("track point 1",)))
@example((gpx_text([gpx_point("45.0", "13.0", "2020-12-18T06:16:10Z")]).replace(
    "<trkseg>", "<trkseg>\0").encode(), ("not a valid GPX",)))   # multi-line lxml message
def test_gpx_path_loader_mutated_file(mutation: tuple[bytes, tuple[str, ...]]) -> None:
    content, names = mutation
    check_loader(load_path, "path.gpx", content, names)


# ---- flight log reader (MCAP) ---------------------------------------------------------------
def _valid_log() -> bytes:
    from flightctl.flightlog.recorder import LogWriter
    from flightctl.flightlog.schema import COLUMNS

    path = WORK / "valid.mcap"
    with LogWriter(path, {"mode": "fuzz"}, {"vehicle/v.toml": VEHICLE.encode()}) as w:
        for k in range(6):
            w.write_row({c: (0.01 * k if c == "t" else None) for c in COLUMNS} |
                        {"phase": "approach", "est_x": 0.1 * k, "iterations": k})
            if k % 3 == 0:
                w.event(0.01 * k, "phase", {"to": "approach"})
        w.close({"result": "ok"})
    return path.read_bytes()


LOG_BYTES = _valid_log()
MCAP_MAGIC = LOG_BYTES[:8]


def read_log_file(path: Path) -> Any:
    from flightctl.flightlog.recorder import read_log

    return read_log(path)


@st.composite
def log_mutation(draw: st.DrawFn) -> bytes:
    data = bytearray(LOG_BYTES)
    how = draw(st.sampled_from(["flip", "set_byte", "truncate", "splice", "delete",
                                "duplicate"]))
    if how == "flip":
        for _ in range(draw(st.integers(1, 4))):
            data[draw(st.integers(8, len(data) - 1))] ^= 1 << draw(st.integers(0, 7))
    elif how == "set_byte":
        data[draw(st.integers(8, len(data) - 1))] = draw(st.integers(0, 255))
    elif how == "truncate":
        data = data[:draw(st.integers(0, len(data) - 1))]
    elif how == "splice":
        at = draw(st.integers(8, len(data)))
        data[at:at] = draw(st.binary(min_size=1, max_size=16))
    elif how == "delete":
        at = draw(st.integers(8, len(data) - 1))
        del data[at:at + draw(st.integers(1, 16))]
    else:
        at = draw(st.integers(8, len(data) - 1))
        data[at:at] = data[at:at + draw(st.integers(1, 64))]
    return bytes(data)


@FUZZ
@given(random_bytes | random_bytes.map(lambda b: MCAP_MAGIC + b))
@example(b"")
@example(MCAP_MAGIC)
def test_log_reader_random_input(content: bytes) -> None:
    check_loader(read_log_file, "flight.mcap", content)


# A damaged log (bit flips, splices, torn records, corrupt lengths) reads its intact prefix
# or raises LogReadError naming the file; never anything else.
@FUZZ
@given(log_mutation())
@example(LOG_BYTES.replace(b'{"schema_version"', b'{"schema_versio\x00"', 1))  # header JSON
def test_log_reader_mutated_file(content: bytes) -> None:
    check_loader(read_log_file, "flight.mcap", content)
