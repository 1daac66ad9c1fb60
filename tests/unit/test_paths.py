import numpy as np
import pytest

from flightctl.errors import ConfigError
from sim.paths import ellipse_path, figure8_path, load_csv_path, make_path


def test_ellipse_has_the_papers_axes_and_constant_speed():
    p = ellipse_path(1.0)
    pts = np.array([p.sample(t).pos for t in np.linspace(0, p.length, 400)])
    assert np.ptp(pts[:, 0]) == pytest.approx(1.0, abs=1e-3)
    assert np.ptp(pts[:, 1]) == pytest.approx(0.5, abs=1e-3)
    speeds = [np.linalg.norm(p.sample(t).vel) for t in np.linspace(0, 5, 50)]
    np.testing.assert_allclose(speeds, 1.0, rtol=1e-6)


def test_curve_acceleration_is_the_derivative_of_velocity():
    for p in (ellipse_path(1.0), figure8_path(1.5)):
        for t in (0.3, 1.1, 2.7):
            h = 1e-4
            fd = (p.sample(t + h).vel - p.sample(t - h).vel) / (2 * h)
            np.testing.assert_allclose(p.sample(t).acc, fd, atol=2e-3)


def test_csv_path_round_trip(tmp_path):
    f = tmp_path / "p.csv"
    f.write_text("t,x,y\n0,0,0\n1,1,0\n2,2,0\n3,3,0\n")
    p = load_csv_path(f)
    assert p.sample(1.5).pos[0] == pytest.approx(1.5)
    assert p.sample(1.5).vel[0] == pytest.approx(1.0)
    assert np.allclose(p.sample(10.0).vel, 0.0)  # at rest after the last sample


@pytest.mark.parametrize("text, match", [
    ("t,x\n0,0\n1,1\n", "missing column 'y'"),
    ("t,x,y\n0,0,0\n0,1,0\n", "time does not increase at sample 2"),
    ("t,x,y\n0,0,0\n1,nan,0\n", "sample 2 has a NaN"),
    ("t,x,y\n0,0,0\n1,abc,0\n", "line 3: cannot read a number"),
    ("t,x,y\n0,0,0\n", "at least 2 samples"),
    ("", "empty file"),
])
def test_bad_csv_gives_a_clear_error(tmp_path, text, match):
    f = tmp_path / "bad.csv"
    f.write_text(text)
    with pytest.raises(ConfigError, match=match) as exc:
        load_csv_path(f)
    assert str(f) in str(exc.value)


def test_unknown_scenario():
    with pytest.raises(ConfigError, match="unknown scenario 'circle'"):
        make_path("circle")


def test_gpx_track_is_converted_and_scaled(data_dir):
    p = make_path(path_file=data_dir / "around-visnjan-with-car.gpx", path_scale=0.1)
    assert np.allclose(p.sample(0.0).pos, 0.0)
    speeds = [np.linalg.norm(p.sample(t).vel) for t in np.arange(0, 500, 0.5)]
    # The car peaks at 12.4 m/s between fixes; at x0.1 and interpolated between irregular fixes
    # the platform stays a walking-pace vehicle.
    assert 0.5 < max(speeds) < 3.0


def test_bad_gpx(tmp_path):
    f = tmp_path / "bad.gpx"
    f.write_text("<gpx><trk><trkseg><trkpt lat='1' lon='2'></trkpt></trkseg></trk></gpx>")
    with pytest.raises(ConfigError, match="time"):
        make_path(path_file=f)
