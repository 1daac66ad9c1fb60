"""`flightctl align` over cflib against a SITL whose platform source reports the deck in a
frame 5 cm and 3 deg away from the drone's: the drone rides the deck along the line, the fit
finds the frame, the file it writes is what `fly --alignment` loads."""

from __future__ import annotations

import json
import math

from flightctl.alignment import load_alignment
from flightctl.beacon.signing import generate_key_file
from flightctl.cli import main
from flightctl.faults.runner import free_udp_port
from flightctl.sitl import Sitl

FRAME = (0.05, -0.03, 0.0, 3.0)   # x, y, z [m], yaw [deg]


def test_align_finds_the_platform_frame_over_the_link(tmp_path, capsys):
    key = generate_key_file(tmp_path / "beacon.key")
    port = free_udp_port()
    out = tmp_path / "alignment.json"
    args = ["--scenario", "line", "--start-on-deck", "--platform-start", "0.5",
            "--platform-frame", ",".join(map(str, FRAME)), "--beacon", f"127.0.0.1:{port}",
            "--beacon-key-file", str(key), "--beacon-rate", "10"]
    with Sitl(args) as sitl:
        code = main(["align", "--uri", sitl.uri, "--beacon", f"udpin:127.0.0.1:{port}",
                     "--key-file", str(key), "--duration", "4", "--out", str(out), "--json"])
    assert code == 0, capsys.readouterr().err
    printed = json.loads(capsys.readouterr().out)
    fit = load_alignment(out)
    assert printed["yaw_deg"] == round(math.degrees(fit.yaw_rad), 4)
    assert abs(math.degrees(fit.yaw_rad) - FRAME[3]) < 0.5
    assert math.dist(fit.offset_m[:2], FRAME[:2]) < 0.015
    assert abs(fit.offset_m[2]) < 0.02 and fit.spread_m > 2.0 and fit.rms_m < 0.04
