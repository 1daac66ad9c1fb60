from pathlib import Path

import pytest

from flightctl.errors import ConfigError
from flightctl.vehicle import load_vehicle


def test_shipped_vehicle_has_the_papers_constants():
    v = load_vehicle()
    assert v.mass_kg == 0.028
    assert v.inertia_kgm2 == (16.82e-6, 16.89e-6, 29.81e-6)
    assert (v.k1_n, v.k2_n, v.k3_n) == (0.0915, 0.0677, 5.49e-4)
    assert (v.q1_m, v.q2_nm) == (5.96e-3, 1.56e-5)
    assert v.moment_arm_m == pytest.approx(0.046 / 2 ** 0.5)


def _write(tmp_path: Path, text: str) -> Path:
    base = (Path(__file__).parents[2] / "flightctl" / "data" / "crazyflie2.toml").read_text()
    p = tmp_path / "v.toml"
    p.write_text(text(base) if callable(text) else text)
    return p


def test_unknown_key_names_file_and_key(tmp_path):
    p = _write(tmp_path, lambda b: b.replace("mass_kg = 0.028", "mass_kg = 0.028\nmas_kg = 1"))
    with pytest.raises(ConfigError) as exc:
        load_vehicle(p)
    assert str(p) in str(exc.value) and "vehicle.mas_kg" in str(exc.value)


def test_negative_mass_is_rejected_with_its_key(tmp_path):
    p = _write(tmp_path, lambda b: b.replace("mass_kg = 0.028", "mass_kg = -0.028"))
    with pytest.raises(ConfigError, match=r"vehicle\.mass_kg.*below the minimum"):
        load_vehicle(p)


def test_wrong_type_and_missing_key(tmp_path):
    p = _write(tmp_path, lambda b: b.replace("ixx_kgm2 = 16.82e-6", 'ixx_kgm2 = "heavy"'))
    with pytest.raises(ConfigError, match=r"inertia\.ixx_kgm2: expected a number"):
        load_vehicle(p)
    p = _write(tmp_path, lambda b: b.replace("q1_m = 5.96e-3\n", ""))
    with pytest.raises(ConfigError, match=r"torque\.q1_m: missing"):
        load_vehicle(p)


def test_unknown_section_and_bad_toml(tmp_path):
    p = _write(tmp_path, lambda b: b + "\n[rotors]\nn = 4\n")
    with pytest.raises(ConfigError, match=r"unknown section \[rotors\]"):
        load_vehicle(p)
    p = _write(tmp_path, "mass = ")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_vehicle(p)


def test_a_vehicle_that_cannot_lift_itself_is_rejected(tmp_path):
    p = _write(tmp_path, lambda b: b.replace("mass_kg = 0.028", "mass_kg = 0.1"))
    with pytest.raises(ConfigError, match="cannot lift"):
        load_vehicle(p)


def test_thrust_inverse_on_a_float_equals_the_array_path_and_inverts_the_curve():
    import numpy as np

    v = load_vehicle()
    forces = np.linspace(-0.05, 0.3, 71)   # below f(0), through hover, beyond the maximum
    as_array = np.asarray(v.command_for_thrust(forces))
    as_floats = [v.command_for_thrust(float(f)) for f in forces]
    assert all(isinstance(u, float) for u in as_floats)
    np.testing.assert_allclose(as_floats, as_array, rtol=0, atol=1e-15)
    assert as_floats[0] == v.command_min and as_floats[-1] == v.command_max
    hover = v.weight_n / 4.0
    assert float(v.thrust_n(v.command_for_thrust(hover))) == pytest.approx(hover, rel=1e-12)
