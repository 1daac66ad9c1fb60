"""``flightctl.link.logrecord``: block planning, rate check, timestamp unwrap and gap counting."""

from __future__ import annotations

import itertools
import math
import random

import pytest

from flightctl.link.logrecord import (
    LOG_MAX_BLOCKS,
    LOG_MAX_LEN,
    LOG_MAX_OPS,
    TYPE_SIZES,
    BlockCounter,
    CsvSink,
    LogPlanError,
    RecordReport,
    TimestampUnwrapper,
    check_output_path,
    count_dropped,
    period_ms_for,
    plan_blocks,
)

TOC = {
    **{f"stateEstimate.{a}": "float" for a in ("x", "y", "z", "vx", "vy", "vz", "roll",
                                                "pitch", "yaw", "qx", "qy", "qz", "qw")},
    **{f"motor.m{i}": "uint16_t" for i in range(1, 5)},
    "pm.vbat": "float", "pm.vbatMV": "uint16_t", "pm.state": "int8_t",
    "pm.batteryLevel": "uint8_t", "supervisor.info": "uint16_t",
    "stateEstimateZ.quat": "uint32_t", "stateEstimateZ.x": "int16_t",
    "radio.rssi": "FP16", "sys.canfly": "uint8_t",
}


def big_toc(n: int, ctype: str = "float") -> dict[str, str]:
    return {f"g{i // 50}.v{i}": ctype for i in range(n)}


def check_plan(names: list[str], toc: dict[str, str], hz: float = 100.0) -> None:
    plan = plan_blocks(names, toc, hz)
    assert len(plan) <= LOG_MAX_BLOCKS
    planned = [v.name for b in plan for v in b.variables]
    assert sorted(planned) == sorted(names)  # each exactly once
    for block in plan:
        assert 0 < block.size <= LOG_MAX_LEN
        assert block.size == sum(TYPE_SIZES[toc[n]] for n in block.names)
        assert block.period_ms == period_ms_for(hz)
    assert [b.index for b in plan] == list(range(len(plan)))
    total = sum(TYPE_SIZES[toc[n]] for n in names)
    assert len(plan) >= math.ceil(total / LOG_MAX_LEN)


def test_exactly_26_bytes_is_one_block():
    names = ["stateEstimate.x", "stateEstimate.y", "stateEstimate.z", "stateEstimate.vx",
             "stateEstimate.vy", "stateEstimate.vz", "motor.m1"]  # 6*4 + 2 = 26
    plan = plan_blocks(names, TOC, 100)
    assert len(plan) == 1 and plan[0].size == 26


def test_27_bytes_needs_two_blocks():
    names = ["stateEstimate.x", "stateEstimate.y", "stateEstimate.z", "stateEstimate.vx",
             "stateEstimate.vy", "stateEstimate.vz", "motor.m1", "pm.state"]  # 27
    plan = plan_blocks(names, TOC, 100)
    assert len(plan) == 2 and sorted(b.size for b in plan) == [1, 26]


def test_the_integration_set_packs_into_two_blocks():
    names = ["stateEstimate.x", "stateEstimate.y", "stateEstimate.z", "stateEstimate.roll",
             "stateEstimate.pitch", "motor.m1", "motor.m2", "motor.m3", "motor.m4", "pm.vbat",
             "stateEstimate.vx", "stateEstimate.vy", "stateEstimate.vz", "stateEstimate.yaw"]
    plan = plan_blocks(names, TOC, 100)
    assert len(plan) == 2  # 48 bytes: the minimum
    check_plan(names, TOC)


def test_many_random_var_sets_pack_within_the_limits():
    rng = random.Random(7)
    toc = {**TOC, **{f"big.f{i}": "float" for i in range(60)},
           **{f"big.h{i}": "int16_t" for i in range(40)},
           **{f"big.b{i}": "uint8_t" for i in range(40)}}
    names = sorted(toc)
    for _ in range(300):
        chosen = rng.sample(names, rng.randint(1, 60))
        check_plan(chosen, toc, rng.choice([1, 10, 25, 50, 100]))


def test_all_one_type_sets_use_the_fewest_blocks():
    for ctype, size in (("float", 4), ("uint16_t", 2), ("uint8_t", 1)):
        per_block = LOG_MAX_LEN // size
        for n in (1, per_block, per_block + 1, 3 * per_block):
            toc = big_toc(n, ctype)
            plan = plan_blocks(list(toc), toc, 100)
            assert len(plan) == math.ceil(n / per_block), (ctype, n)


def test_16_full_blocks_fit_and_17_are_refused():
    toc = big_toc(16 * 6 + 1)  # floats: 6 per block
    names = list(toc)
    assert len(plan_blocks(names[:96], toc, 100)) == 16
    with pytest.raises(LogPlanError, match=r"need 17 log blocks.*at most 16"):
        plan_blocks(names, toc, 100)


def test_128_vars_fit_and_129_are_refused():
    toc = big_toc(129, "uint8_t")  # 129 bytes: 5 blocks, only the op count is over
    names = list(toc)
    assert sum(len(b.variables) for b in plan_blocks(names[:128], toc, 100)) == LOG_MAX_OPS
    with pytest.raises(LogPlanError, match=r"129 variables.*at most 128"):
        plan_blocks(names, toc, 100)


def test_unknown_variable_is_named_with_close_suggestions():
    with pytest.raises(LogPlanError) as err:
        plan_blocks(["stateEstimate.x", "pm.vbatt", "stateEstimat.z"], TOC, 100)
    msg = str(err.value)
    assert "'pm.vbatt' is not in the log TOC" in msg and "did you mean pm.vbat" in msg
    assert "'stateEstimat.z'" in msg and "stateEstimate.z" in msg
    assert "stateEstimate.x'" not in msg
    assert isinstance(err.value, ValueError)


def test_unknown_variable_without_a_close_name_has_no_suggestion():
    with pytest.raises(LogPlanError, match=r"'zzz\.qqq' is not in the log TOC$"):
        plan_blocks(["zzz.qqq"], TOC, 100)


def test_duplicate_and_empty_var_lists_are_refused():
    with pytest.raises(LogPlanError, match="listed twice"):
        plan_blocks(["pm.vbat", "pm.vbat"], TOC, 100)
    with pytest.raises(LogPlanError, match="no log variables"):
        plan_blocks([], TOC, 100)


@pytest.mark.parametrize("hz,period", [(100, 10), (50, 20), (33.33, 30), (25, 40), (10, 100),
                                       (1, 1000), (2.5, 400)])
def test_rates_that_are_whole_10ms_periods(hz, period):
    assert period_ms_for(hz) == period


@pytest.mark.parametrize("hz", [0, 0.5, 100.5, 200, -1, math.nan, math.inf])
def test_rates_outside_1_to_100_hz_are_refused(hz):
    with pytest.raises(LogPlanError, match=r"outside 1\.\.100 Hz"):
        period_ms_for(hz)


def test_a_rate_between_periods_is_refused_with_the_nearest_rates():
    with pytest.raises(LogPlanError, match=r"30 is not a whole number.*25, 33\.33 Hz"):
        plan_blocks(["pm.vbat"], TOC, 30)


def test_unwrap_24_bit_timestamp_across_the_wrap():
    unwrap = TimestampUnwrapper()
    out = [unwrap(r) for r in (0xFFFFF6, 0xFFFFFF, 3, 13)]
    assert out == [0xFFFFF6, 0xFFFFFF, 0x1000003, 0x100000D]
    assert all(b > a for a, b in itertools.pairwise(out))


def test_unwrap_over_two_wraps_and_late_packet():
    unwrap = TimestampUnwrapper()
    t, out = 0, []
    for _ in range(3 * 4096):  # 3 wraps in 4096-ms steps
        out.append(unwrap(t % (1 << 24)))
        t += 4096
    assert out == list(range(0, t, 4096))
    assert unwrap((t - 4096 - 10) % (1 << 24)) == t - 4096 - 10  # late, not a wrap
    assert unwrap(t % (1 << 24)) == t


def test_gap_counting_with_drops_and_the_wrap():
    period = 10
    start = (1 << 24) - 55  # wraps mid-sequence
    full = [(start + k * period) % (1 << 24) for k in range(100)]
    assert count_dropped(full, period) == 0
    lost = {3, 4, 5, 50, 51, 97}  # the wrap is between k = 5 and 6
    kept = [t for k, t in enumerate(full) if k not in lost]
    assert count_dropped(kept, period) == len(lost)


def test_gap_counting_tolerates_tick_jitter_and_ignores_duplicates():
    c = BlockCounter(period_ms=20)
    for t in (0, 21, 39, 61, 61, 120, 139):  # 61 twice; 80 and 100 missing
        c.add(t)
    assert (c.received, c.dropped, c.late) == (7, 2, 1)


def test_mcap_output_is_refused(tmp_path):
    with pytest.raises(LogPlanError, match="MCAP output is not supported"):
        check_output_path(tmp_path / "run.mcap")
    assert check_output_path(tmp_path / "run.csv").name == "run.csv"


def test_csv_sink_is_readable_by_pandas_in_one_call(tmp_path):
    pd = pytest.importorskip("pandas")
    path = tmp_path / "r.csv"
    with path.open("w") as f:
        sink = CsvSink(f, ["a.x", "b.y"], {"uri": "udp://x", "note": "# inside json"})
        sink.write(1000, 0.01, 0, {"a.x": 0.1 + 0.2})
        sink.write(1010, 0.02, 1, {"b.y": 7})
        sink.trailer(RecordReport("udp://x", str(path), 100.0, 0.02, 2))
    df = pd.read_csv(path, comment="#")
    assert list(df.columns) == ["t_fw_s", "t_host_s", "block", "a.x", "b.y"]
    assert df["t_fw_s"].tolist() == [1.0, 1.01]
    assert df["a.x"][0] == 0.1 + 0.2 and math.isnan(df["a.x"][1]) and df["b.y"][1] == 7
