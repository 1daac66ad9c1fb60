"""The SITL's memory subsystem through cflib's own Memory API over udp:// (no mocks): what
cflib enumerates at connect, the EEPROM config block, the decks' memories, and a trajectory
uploaded to the trajectory memory and flown by the high-level commander."""

from __future__ import annotations

import time

import numpy as np
import pytest
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.mem import MemoryElement, Poly4D
from cflib.crazyflie.mem.deck_memory import SyncDeckMemoryManager
from cflib.crazyflie.mem.lighthouse_memory import LighthouseBsGeometry, LighthouseMemHelper
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
from cflib.utils.callbacks import Syncer

from flightctl.link.options import TOC_CACHE_DIR
from flightctl.sitl import Sitl
from tests.integration.cfclient import connect  # noqa: F401  (loads cflib's drivers)

pytestmark = pytest.mark.sitl


def _read(scf: SyncCrazyflie, mem: MemoryElement, addr: int, length: int) -> bytes | None:
    """cflib's raw ``Memory.read``; None when the Crazyflie refused it."""
    got: list[bytes | None] = []
    ok = lambda m, a, data: m.id == mem.id and got.append(bytes(data))    # noqa: E731
    bad = lambda m, a, data: m.id == mem.id and got.append(None)          # noqa: E731
    scf.cf.mem.mem_read_cb.add_callback(ok)
    scf.cf.mem.mem_read_failed_cb.add_callback(bad)
    try:
        scf.cf.mem.read(mem, addr, length)
        deadline = time.monotonic() + 3.0
        while not got and time.monotonic() < deadline:
            time.sleep(0.005)
    finally:
        scf.cf.mem.mem_read_cb.remove_callback(ok)
        scf.cf.mem.mem_read_failed_cb.remove_callback(bad)
    assert got, "no answer to a memory read"
    return got[0]


def _sync(call, *args):
    """A cflib call that reports through one callback, made blocking: its first argument."""
    syncer = Syncer()
    call(*args, syncer.success_cb)
    syncer.wait()
    return syncer.success_args[0]


def _update(element: MemoryElement) -> None:
    syncer = Syncer()
    element.update(lambda *_: syncer.success_cb())
    syncer.wait()


def test_cflib_enumerates_the_memories_and_reads_and_writes_them(tmp_path):
    TOC_CACHE_DIR.mkdir(parents=True, exist_ok=True)
    with Sitl(["--platform-start", "1000", "--decks", "lighthouse,ledring"]) as s:
        with SyncCrazyflie(s.uri, cf=Crazyflie(rw_cache=str(TOC_CACHE_DIR))) as scf:
            mem = scf.cf.mem
            types = [m.type for m in mem.mems]
            assert types[:3] == [MemoryElement.TYPE_I2C, MemoryElement.TYPE_TRAJ,
                                 MemoryElement.TYPE_MEMORY_TESTER], "firmware boot order"
            decks = {m.elements.get("Board name") for m in mem.get_mems(MemoryElement.TYPE_1W)}
            assert decks == {"bcLighthouse4", "bcLedRing"}, "one 1-wire memory per deck"
            for kind in (MemoryElement.TYPE_DECK_MEMORY, MemoryElement.TYPE_LH,
                         MemoryElement.TYPE_DRIVER_LED, MemoryElement.TYPE_DRIVER_LEDTIMING):
                assert len(mem.get_mems(kind)) == 1, MemoryElement.type_to_string(kind)

            eeprom = mem.get_mems(MemoryElement.TYPE_I2C)[0]
            _update(eeprom)
            assert eeprom.valid and eeprom.elements["radio_channel"] == 80
            assert eeprom.elements["radio_address"] == 0xE7E7E7E7E7
            eeprom.elements["radio_channel"] = 42
            eeprom.elements["roll_trim"] = 0.5
            syncer = Syncer()
            eeprom.write_data(lambda *_: syncer.success_cb())
            syncer.wait()
            _update(eeprom)
            assert eeprom.valid and eeprom.elements["radio_channel"] == 42
            assert _read(scf, eeprom, 0x1FF0, 24) is None, "past the EEPROM's end: EIO"

            tester = mem.get_mems(MemoryElement.TYPE_MEMORY_TESTER)[0]
            assert _read(scf, tester, 250, 10) == bytes((250 + i) & 0xFF for i in range(10))

            deck_mems = SyncDeckMemoryManager(
                mem.get_mems(MemoryElement.TYPE_DECK_MEMORY)[0]).query_decks()
            assert [d.name for d in deck_mems.values()] == ["bcLighthouse4"]
            fpga = next(iter(deck_mems.values()))
            assert fpga.is_started and fpga.supports_fw_upgrade
            assert fpga.required_length == 104092

            helper = LighthouseMemHelper(scf.cf)
            geos = _sync(helper.read_all_geos)
            assert sorted(geos) == [0, 1, 2, 3], "4 base stations (CONFIG_..._MAX_N_BS)"
            assert not any(g.valid for g in geos.values()), "nothing stored yet"
            geo = LighthouseBsGeometry()
            geo.origin, geo.valid = [1.0, 2.0, 3.0], True
            geo.rotation_matrix = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
            assert _sync(helper.write_geos, {1: geo})
            back = _sync(helper.read_all_geos)[1]
            assert back.valid and back.origin == [1.0, 2.0, 3.0]
        report = s.stop()
    assert report is not None
    memory = report["memory"]
    assert memory["config_block"]["valid"] and memory["config_block"]["radio_channel"] == 42
    assert memory["config_block"]["roll_trim"] == 0.5
    # cflib's helper asks for 16 base stations, twice: the firmware refuses ids 4-15
    assert memory["refused"] == {"read_eeprom": 1, "read_lighthouse": 2 * 12}
    assert report["malformed"] == {}


def _rest_to_rest(p0: float, p1: float, duration: float) -> list[float]:
    """c_0..c_7 of p0 + (p1 - p0) (35 u^4 - 84 u^5 + 70 u^6 - 20 u^7), u = t / T."""
    shape = [0.0, 0.0, 0.0, 0.0, 35.0, -84.0, 70.0, -20.0]
    c = [(p1 - p0) * a / duration ** k for k, a in enumerate(shape)]
    c[0] += p0
    return c


def test_an_uploaded_trajectory_is_flown_relative_to_the_hover_point(tmp_path):
    """As cflib's autonomous_sequence_high_level does: upload Poly4D pieces, define, take
    off, start relative to where the drone hovers, land; judged from the ground truth."""
    truth = tmp_path / "truth.csv"
    flat = Poly4D.Poly([0.0] * 8)
    out = Poly4D(1.2, x=Poly4D.Poly(_rest_to_rest(0.0, 0.4, 1.2)), y=flat, z=flat, yaw=flat)
    side = Poly4D(1.2, x=Poly4D.Poly([0.4] + [0.0] * 7),
                  y=Poly4D.Poly(_rest_to_rest(0.0, 0.3, 1.2)), z=flat, yaw=flat)
    TOC_CACHE_DIR.mkdir(parents=True, exist_ok=True)
    with Sitl(["--platform-start", "1000", "--state-noise", "0.0005",
               "--truth-log", str(truth)]) as s:
        with SyncCrazyflie(s.uri, cf=Crazyflie(rw_cache=str(TOC_CACHE_DIR))) as scf:
            traj_mem = scf.cf.mem.get_mems(MemoryElement.TYPE_TRAJ)[0]
            traj_mem.trajectory = [out, side]
            assert traj_mem.write_data_sync()
            uploaded = b"".join(bytes(p.pack()) for p in (out, side))
            assert _read(scf, traj_mem, 0, 24) == uploaded[:24], "reads back what was written"
            hl = scf.cf.high_level_commander
            hl.define_trajectory(1, 0, 2)
            hl.takeoff(0.4, 1.0)
            time.sleep(1.3)
            hl.start_trajectory(1, 1.0, relative_position=True)
            time.sleep(2.7)
            hl.land(0.0, 1.0)
            time.sleep(1.3)
        report = s.stop()
    assert report is not None
    assert report["high_level"]["commands"]["start_trajectory"] == 1
    assert report["high_level"]["unsupported"] == {}
    t = np.loadtxt(truth, delimiter=",", skiprows=1)
    pos = t[:, 1:4]
    start = pos[0]
    corner = start + np.array([0.4, 0.0, 0.4])
    end = start + np.array([0.4, 0.3, 0.4])
    assert np.linalg.norm(pos - corner, axis=1).min() < 0.05, "out along x"
    assert np.linalg.norm(pos - end, axis=1).min() < 0.04, "then along y"
    assert pos[-1, 2] < 0.02 and report["touchdowns"], "landed"
    assert np.linalg.norm(pos[-1, :2] - end[:2]) < 0.08, "landed below the trajectory's end"
