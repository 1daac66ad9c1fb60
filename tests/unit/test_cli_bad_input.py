"""Bad input on the command line: one line naming the flag (or the combination) and what is
allowed, exit 2, before any socket, world or file exists. Each case broke once (a traceback,
a run with the value ignored, or a silent default)."""

import pytest

from flightctl.cli import main

CASES = [
    ("model --ts 0", "--ts"), ("model --ts -0.01", "--ts"), ("model --ts nan", "--ts"),
    ("model --ts 1e308", "--ts"),
    ("sim --scenario line --speed 1e308", "--speed"), ("sim --start nan,0,0", "--start"),
    ("sim --start 1,2", "--start"), ("sim --horizon -3", "--horizon"),
    ("sim --horizon 0", "--horizon"), ("sim --duration inf", "--duration"),
    ("sim --through-firmware", "--through-firmware needs --land"),
    ("sim --beacon-noise 0.1", "--beacon-noise needs --beacon-rate"),
    ("sim --land --beacon-rate 0", "--beacon-rate"),
    ("demo --speed nan", "--speed"), ("demo --scenario circle", "--scenario"),
    ("bench --sitl --seconds -5", "--seconds"),
    ("fly --uri garbage --insecure", "--uri"), ("identify --uri usb:// ", "--uri"),
    ("mc --loss 1", "--loss"), ("mc --runs 0", "--runs"), ("mc --latency-ms -1", "--latency-ms"),
    ("mc --wind nan", "--wind"), ("mc --workers 0", "--workers"),
    ("mc --beacon-vel-noise 0.05", "--beacon-vel-noise needs --beacon-rate"),
    ("mc --beacon-latency-ms 80", "--beacon-latency-ms needs --beacon-rate"),
    ("mc --beacon-rate 10 --platform-model kalman", "--platform-model"),
    ("mc --beacon-rate 0", "--beacon-rate"), ("mc --friction -0.1", "--friction"),
    ("mc --friction nan", "--friction"),
    ("report --runs 0", "--runs"), ("sim --path-scale 0", "--path-scale"),
    ("fly --uri radio://0/80/2M --insecure", "--alignment: missing"),
    ("fly --uri udp://127.0.0.1:9 --insecure --alignment nope.json", "no alignment file"),
    ("fly --uri udp://127.0.0.1:9 --insecure --alignment a.json --no-alignment",
     "--no-alignment"),
    ("align --uri udp://127.0.0.1:9 --insecure --duration 0", "--duration"),
    ("fly --uri udp://127.0.0.1:9 --insecure --platform-frame enu", "--platform-frame"),
]


@pytest.mark.parametrize(("argv", "names"), CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_naming_it_and_exit_2(argv, names, capsys, tmp_path,
                                                    monkeypatch):
    monkeypatch.chdir(tmp_path)          # nothing may be written, not even out/
    code = main(argv.split())
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and names in err, err
    assert list(tmp_path.iterdir()) == []


def test_a_reader_that_closes_the_pipe_early_ends_quietly():
    """1 MB into `| head -1`: the write fails with a broken pipe, which must end the command
    quietly with exit 0 (not a traceback)."""
    import subprocess
    import sys

    prog = ("import sys\nfrom flightctl.cli_types import quiet_broken_pipe\n"
            "def main():\n    for _ in range(1000):\n        print('x' * 1000)\n    return 0\n"
            "sys.exit(quiet_broken_pipe(main))\n")
    out = subprocess.run(f"{sys.executable} -c \"$PROG\" | head -1; exit ${{PIPESTATUS[0]}}",
                         shell=True, executable="/bin/bash", capture_output=True, text=True,
                         timeout=60, env={"PROG": prog, "PATH": "/usr/bin:/bin"})
    assert out.stdout == "x" * 1000 + "\n"
    assert out.stderr == "" and out.returncode == 0


def test_bad_files_are_one_line_naming_the_file_and_what(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    huge = tmp_path / "huge.csv"
    huge.write_text("t,x,y\n0,0,0\n1,1e300,0\n2,2,0\n")
    neg = tmp_path / "neg.toml"
    neg.write_text("max_duration_s = -5\n")
    logdir = tmp_path / "logs"
    logdir.mkdir()
    cases = [(["sim", "--path", str(huge)], "from the origin"),
             (["mc", "--path", str(huge), "--runs", "1"], "from the origin"),
             (["config", "show", "--config", str(neg)], "FlightConfig.max_duration_s"),
             (["fly", "--uri", "udp://127.0.0.1:9", "--insecure", "--beacon",
               "udpin:127.0.0.1:0", "--origin", "45,13,0", "--log", str(logdir)],
              "is a directory")]
    for argv, what in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and what in err, (argv, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["huge.csv", "logs", "neg.toml"]
    assert list(logdir.iterdir()) == []
