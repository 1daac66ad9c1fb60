"""`flightctl bench --logs` on a short real SITL flight: the numbers it reports are real."""

from __future__ import annotations

from flightctl.bench.logs import format_report, run


def test_log_bench_flies_and_times_a_real_log(tmp_path):
    r = run(flight_s=3.0, repeats=2, out_dir=tmp_path)
    # The requested time, then the landing in place the time limit asks for (<= 15 s).
    assert 3.0 <= r["flight_s"] <= 3.0 + 15.0, r["flight_s"]
    assert r["ticks"] >= 250 and r["csv_rows"] == r["ticks"] and r["one_row_per_tick"]
    assert 0 < r["pandas_open_s"]["median"] <= r["pandas_open_s"]["max"]
    assert (tmp_path / "flight.mcap").stat().st_size / 1e6 == r["log_mb"]
    assert "one row per tick: True" in format_report(r)
