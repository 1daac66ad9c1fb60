"""uSD-deck log decoder and `flightctl logs usd`: files built by an independent encoder."""

from __future__ import annotations

import csv
import json
import re
import struct
from pathlib import Path

import numpy as np
import pytest

from flightctl.cli import main
from flightctl.flightlog.usd import UsdFormatError, decode_usd, read_usd

FIXED = 0xFFFF
TDOA = 0x0007
CRASH = 0x0002
VarSpec = list[tuple[str, str]]
TypeSpec = tuple[int, str, VarSpec]
Record = tuple[int, int, tuple[float | int, ...]]


def firmware_crc32(data: bytes) -> int:
    """Bitwise reflected CRC32 (poly 0xEDB88320, init/xorout 0xFFFFFFFF), as in crc32.c."""
    rem = 0xFFFFFFFF
    for byte in data:
        rem ^= byte
        for _ in range(8):
            rem = (rem >> 1) ^ 0xEDB88320 if rem & 1 else rem >> 1
    return rem ^ 0xFFFFFFFF


def encode(types: list[TypeSpec], records: list[Record], version: int = 2,
           magic: int = 0xBC) -> bytes:
    """Write a log the way usddeck.c does: header, packed records, CRC32 trailer."""
    out = bytearray(struct.pack("<BHH", magic, version, len(types)))
    fmt = {}
    for eid, name, variables in types:
        out += struct.pack("<H", eid) + name.encode() + b"\0"
        out += struct.pack("<H", len(variables))
        for vname, code in variables:
            out += f"{vname}({code})".encode() + b"\0"
        fmt[eid] = "".join(code for _, code in variables)
    stamp = "I" if version == 1 else "Q"
    for eid, ticks, values in records:
        out += struct.pack(f"<H{stamp}{fmt.get(eid, '')}", eid, ticks, *values)
    return bytes(out) + struct.pack("<I", firmware_crc32(bytes(out)))


FIXED_VARS: VarSpec = [("stateEstimate.x", "f"), ("motor.m1", "H"), ("pm.state", "b"),
                       ("radio.rssi", "B"), ("gyro.xRaw", "h"), ("tick.count", "I"),
                       ("ctrl.err", "i")]
TDOA_VARS: VarSpec = [("idA", "B"), ("idB", "B"), ("distanceDiff", "e"),
                      ("stateEstimate.z", "f")]
TYPES: list[TypeSpec] = [(FIXED, "fixedFrequency", FIXED_VARS), (TDOA, "estTDOA", TDOA_VARS)]
T0_US = 5_000_000_000  # > 2**32: needs the u64 timestamp


def fixed_row(i: int) -> tuple[float | int, ...]:
    return (0.25 * i - 1.0, 40000 + i, -3 + i, 200 + i, -30000 + i, 4_000_000_000 + i,
            -2_000_000_000 - i)


def sample_records() -> list[Record]:
    """Ten 100 Hz fixed-frequency records with three TDOA events in between."""
    recs: list[Record] = []
    for i in range(10):
        recs.append((FIXED, T0_US + 10_000 * i, fixed_row(i)))
        if i in (2, 5, 8):
            recs.append((TDOA, T0_US + 10_000 * i + 1234, (i, i + 1, 0.5 * i, 1.5 + i)))
    return recs


@pytest.fixture
def sample() -> bytes:
    return encode(TYPES, sample_records())


def test_round_trip_fixed_frequency_all_integer_and_float_types(sample: bytes) -> None:
    log = decode_usd(sample)
    assert log.version == 2
    assert set(log.event_types) == {FIXED, TDOA}
    assert log.event_types[FIXED].is_fixed_frequency
    assert [v.type_code for v in log.event_types[FIXED].variables] == list("fHbBhIi")
    ff = log.events["fixedFrequency"]
    assert ff["t_s"] == pytest.approx([T0_US * 1e-6 + 0.01 * i for i in range(10)], abs=1e-9)
    rows = [fixed_row(i) for i in range(10)]
    for j, (name, _) in enumerate(FIXED_VARS):
        assert ff[name].tolist() == [r[j] for r in rows], name
    assert ff["motor.m1"].dtype == np.uint16 and ff["pm.state"].dtype == np.int8
    assert ff["tick.count"].dtype == np.uint32 and ff["ctrl.err"].dtype == np.int32
    assert ff["stateEstimate.x"].dtype == np.float32
    assert log.crc == firmware_crc32(sample[:-4])


def test_round_trip_event_triggered_payload_with_fp16(sample: bytes) -> None:
    ev = decode_usd(sample).events["estTDOA"]
    assert ev["t_s"] == pytest.approx([(T0_US + 10_000 * i + 1234) * 1e-6 for i in (2, 5, 8)],
                                      abs=1e-9)
    assert ev["idA"].tolist() == [2, 5, 8] and ev["idB"].tolist() == [3, 6, 9]
    assert ev["distanceDiff"].dtype == np.float16
    assert ev["distanceDiff"].tolist() == [1.0, 2.5, 4.0]
    assert ev["stateEstimate.z"].tolist() == [3.5, 6.5, 9.5]


def test_version_1_has_u32_millisecond_timestamps() -> None:
    data = encode([(FIXED, "fixedFrequency", [("a.b", "f")])],
                  [(FIXED, 1500, (1.0,)), (FIXED, 1520, (2.0,))], version=1)
    log = decode_usd(data)
    assert log.version == 1
    assert log.events["fixedFrequency"]["t_s"].tolist() == pytest.approx([1.5, 1.52])
    assert log.events["fixedFrequency"]["a.b"].tolist() == [1.0, 2.0]


def test_declared_event_type_without_records_has_empty_arrays() -> None:
    types: list[TypeSpec] = [*TYPES, (CRASH, "crash", [])]
    log = decode_usd(encode(types, sample_records()))
    assert log.count("crash") == 0 and log.count("estTDOA") == 3
    assert log.event_types[CRASH].variables == ()


def test_bad_crc_states_stored_and_computed(sample: bytes) -> None:
    bad = sample[:-4] + struct.pack("<I", 0x12345678)
    with pytest.raises(UsdFormatError) as info:
        decode_usd(bad)
    msg = str(info.value)
    assert "bad CRC" in msg and "stored 0x12345678" in msg
    assert f"computed 0x{firmware_crc32(sample[:-4]):08X}" in msg
    assert info.value.offset == len(sample) - 4
    assert decode_usd(bad, verify_crc=False).count("fixedFrequency") == 10


def test_flipped_value_byte_fails_the_crc(sample: bytes) -> None:
    corrupt = bytearray(sample)
    corrupt[-10] ^= 0x01  # inside the last record's values
    with pytest.raises(UsdFormatError, match="bad CRC"):
        decode_usd(bytes(corrupt))


def _record_starts(data: bytes) -> list[int]:
    size = {FIXED: 2 + 8 + 4 + 2 + 1 + 1 + 2 + 4 + 4, TDOA: 2 + 8 + 1 + 1 + 2 + 4}
    header_len = len(encode(TYPES, [])) - 4
    starts, pos = [], header_len
    while pos < len(data) - 4:
        starts.append(pos)
        pos += size[struct.unpack_from("<H", data, pos)[0]]
    return starts


def test_every_truncation_is_a_format_error_naming_an_offset(sample: bytes) -> None:
    for cut in range(len(sample)):
        with pytest.raises(UsdFormatError) as info:
            decode_usd(sample[:cut])
        assert 0 <= info.value.offset <= cut, cut
        assert re.search(r"byte offset \d+", str(info.value)), cut


def test_truncation_inside_a_record_names_that_record(sample: bytes) -> None:
    starts = _record_starts(sample)
    assert len(starts) == 13
    for k in (0, 4, 12):
        cut = starts[k] + 5 + 4  # 5 bytes into record k; the last 4 bytes pose as the CRC
        with pytest.raises(UsdFormatError) as info:
            decode_usd(sample[:cut])
        assert f"record #{k}" in str(info.value) and "truncated" in str(info.value)
        assert info.value.offset == starts[k]


def test_truncation_inside_the_header_names_the_header_field(sample: bytes) -> None:
    name_at = 5 + 2  # after magic, version, count, first event id
    with pytest.raises(UsdFormatError) as info:
        decode_usd(sample[:name_at + 3 + 4])
    assert "event type #0 name" in str(info.value) and info.value.offset == name_at
    with pytest.raises(UsdFormatError, match=r"truncated file: 5 bytes.*byte offset 5"):
        decode_usd(sample[:5])


def test_wrong_magic_and_unsupported_version() -> None:
    with pytest.raises(UsdFormatError, match=r"bad magic 0xBD.*byte offset 0"):
        decode_usd(encode(TYPES, sample_records(), magic=0xBD))
    with pytest.raises(UsdFormatError, match=r"unsupported version 3.*byte offset 1"):
        decode_usd(encode(TYPES, [], version=3))
    with pytest.raises(UsdFormatError, match="empty file"):
        decode_usd(b"")


def test_unknown_event_id_names_id_and_offset() -> None:
    recs = sample_records()
    recs.insert(3, (0x0042, T0_US, ()))
    data = encode(TYPES, recs)
    with pytest.raises(UsdFormatError) as info:
        decode_usd(data)
    assert "record #3: unknown event id 0x0042" in str(info.value)
    assert info.value.offset == _record_starts(encode(TYPES, sample_records()))[3]


@pytest.mark.parametrize("spec, match", [
    ("pm.vbat(d)", r"unknown type code 'd' in variable #0 of event type 'fixedFrequency'"),
    ("pm.vbat", r"'pm.vbat' is not of the form 'name\(T\)'"),
])
def test_bad_variable_descriptor(spec: str, match: str) -> None:
    body = struct.pack("<BHHH", 0xBC, 2, 1, FIXED) + b"fixedFrequency\0"
    body += struct.pack("<H", 1) + spec.encode() + b"\0"
    data = body + struct.pack("<I", firmware_crc32(body))
    with pytest.raises(UsdFormatError, match=match) as info:
        decode_usd(data)
    assert info.value.offset == 5 + 2 + len(b"fixedFrequency\0") + 2


def test_read_usd_reads_a_file(tmp_path: Path, sample: bytes) -> None:
    f = tmp_path / "log00"
    f.write_bytes(sample)
    assert read_usd(f).count("estTDOA") == 3


# --- CLI -----------------------------------------------------------------------------------


@pytest.fixture
def log_file(tmp_path: Path, sample: bytes) -> Path:
    f = tmp_path / "log00"
    f.write_bytes(sample)
    return f


def test_cli_summary(log_file: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["logs", "usd", str(log_file)]) == 0
    out = capsys.readouterr().out
    assert "version 2" in out and "13 records" in out
    assert re.search(r"0xFFFF fixedFrequency: 10 records, 100\.0 Hz", out)
    assert re.search(r"0x0007 estTDOA: 3 records, 33\.3 Hz; idA\(B\)", out)
    assert "(0.090 s)" in out


def test_cli_json_summary(log_file: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["logs", "usd", str(log_file), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["version"] == 2 and s["records"] == 13
    by_name = {e["name"]: e for e in s["event_types"]}
    assert by_name["fixedFrequency"]["count"] == 10
    assert by_name["fixedFrequency"]["rate_hz"] == pytest.approx(100.0)
    assert by_name["estTDOA"]["t_start_s"] == pytest.approx((T0_US + 21_234) * 1e-6)
    assert s["duration_s"] == pytest.approx(0.09)


def _read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def test_cli_csv_one_file_per_event_type(log_file: Path, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "export.csv"
    assert main(["logs", "usd", str(log_file), "--csv", str(out)]) == 0
    assert not out.exists()
    ff = _read_csv(tmp_path / "export_fixedFrequency.csv")
    assert len(ff) == 10
    assert list(ff[0]) == ["t_s", *(n for n, _ in FIXED_VARS)]
    assert float(ff[3]["t_s"]) == pytest.approx(T0_US * 1e-6 + 0.03, abs=1e-9)
    assert float(ff[3]["stateEstimate.x"]) == -0.25
    assert int(ff[3]["tick.count"]) == 4_000_000_003 and int(ff[3]["ctrl.err"]) == -2_000_000_003
    ev = _read_csv(tmp_path / "export_estTDOA.csv")
    assert [r["idA"] for r in ev] == ["2", "5", "8"]
    assert [float(r["distanceDiff"]) for r in ev] == [1.0, 2.5, 4.0]
    assert "export_estTDOA.csv" in capsys.readouterr().out


def test_cli_csv_single_event_type_writes_out_itself(tmp_path: Path) -> None:
    f = tmp_path / "log01"
    f.write_bytes(encode([(FIXED, "fixedFrequency", [("a.b", "f")])],
                         [(FIXED, 2_000_000, (0.1,)), (FIXED, 2_010_000, (0.2,))]))
    out = tmp_path / "one.csv"
    assert main(["logs", "usd", str(f), "--csv", str(out)]) == 0
    rows = _read_csv(out)
    assert [(r["t_s"], r["a.b"]) for r in rows] == [("2.000000", "0.1"), ("2.010000", "0.2")]


def test_cli_bad_file_exits_2_with_one_line(log_file: Path, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    log_file.write_bytes(log_file.read_bytes()[:-7])
    assert main(["logs", "usd", str(log_file)]) == 2
    err = capsys.readouterr()
    assert err.out == ""
    lines = err.err.strip().splitlines()
    assert len(lines) == 1 and str(log_file) in lines[0] and "truncated" in lines[0]
    missing = tmp_path / "nope"
    assert main(["logs", "usd", str(missing)]) == 2
    assert str(missing) in capsys.readouterr().err
