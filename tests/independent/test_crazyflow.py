"""The unchanged flight loop against a Crazyflie model this project did not write: crazyflow's
system-identified ``cf2x_L250`` (utiasDSL; 32.8 g against the vehicle file's 28 g, its own
identified attitude loop and, in ``so_rpy_rotor``, its rotor lag), behind the SITL's firmware
services, in lock-step with 10 ms of link latency and seed noise.

``make test`` creates the crazyflow environment (``make crazyflow``); these tests fail, with
the one line saying so, when it is missing."""

from dataclasses import replace

import numpy as np
import pytest

from flightctl.flightconfig import FlightConfig
from flightctl.identify_link import attitude_loop_from_file, fit_with_gain
from flightctl.vehicle import load_vehicle
from sim.independent.crazyflow_plant import CHUNK, _server, model_info
from sim.independent.hover_check import hover_error
from sim.lockstep_landing import LandingRunConfig, run_landing_firmware
from tests.conftest import DATA

V = load_vehicle()
LOOP_FILES = {m: DATA / "crazyflow" / f"attitude_loop_{m}.json" for m in ("so_rpy", "so_rpy_rotor")}


def _cfg(model: str, seed: int) -> LandingRunConfig:
    return LandingRunConfig(noise="seed", seed=seed, latency_s=0.01,
                            plant=f"crazyflow:{model}")


def test_the_plant_is_crazyflows_identified_model_not_the_vehicle_file():
    info = model_info("so_rpy_rotor")
    assert info["crazyflow"] == "0.4.0" and info["rotor_dynamics"] is True
    assert info["mass_kg"] == pytest.approx(0.0328)       # heavier than the file's 28 g
    assert V.mass_kg == pytest.approx(0.028)


@pytest.mark.parametrize("model", ["so_rpy", "so_rpy_rotor"])
def test_hover_settles_within_a_centimetre_of_its_height_in_3_s(model):
    for seed in (0,):
        r = hover_error(V, _cfg(model, seed))
        assert r["max_abs_m"] <= 0.01, r
        # The 14.5 % weight the file does not know is what the thrust scale absorbed.
        assert r["thrust_scale"]["value"] == pytest.approx(0.028 / 0.0328 * 1.02, abs=0.03)


def test_without_the_thrust_scale_estimate_the_hover_sags():
    flight = FlightConfig().with_(estimate_thrust_scale=False)
    r = hover_error(V, _cfg("so_rpy", 0), flight=flight)
    assert r["mean_m"] < -0.03, r     # m g / cos, 14.5 % short: about 6 cm of sag


@pytest.mark.parametrize("model,scenario,loop_file", [
    ("so_rpy", "line", False), ("so_rpy_rotor", "line", False),
    ("so_rpy", "ellipse", True), ("so_rpy_rotor", "ellipse", True)])
def test_lands_on_the_moving_deck(model, scenario, loop_file):
    flight = FlightConfig()
    if loop_file:
        flight = flight.with_(attitude_loop=attitude_loop_from_file(LOOP_FILES[model],
                                                                    flight.attitude_loop))
    for seed in (0,):   # 20 seeds a row: docs/results.md, "Against crazyflow's ..."
        s = run_landing_firmware(V, scenario, flight, _cfg(model, seed))
        assert s["landed"], (model, scenario, seed, s["final_phase"], s["landing_checks"])
        assert s["aborts"] == 0


@pytest.mark.parametrize("model", ["so_rpy", "so_rpy_rotor"])
def test_the_identified_loop_file_describes_crazyflows_model(model):
    """`flightctl identify` over cflib against `python -m sim --plant crazyflow:MODEL` wrote
    the file; an 8 deg roll step on the bare model, fitted the same way, agrees with it."""
    fitted = attitude_loop_from_file(LOOP_FILES[model], FlightConfig().attitude_loop)
    server = _server(model)
    hover = 0.0328 * 9.81 / 1.02
    x = np.zeros(14)
    x[6], x[13] = 1.0, hover
    step = np.radians(8.0)
    t, y = [0.0], [0.0]
    for k in range(60):
        cmd = (step if k >= 5 else 0.0, 0.0, 0.0, hover)
        states = server.advance(np.array([*x, *cmd, 0.0, 0.0, 0.0]))
        x = states[-1]
        qx, qy, qz, qw = x[3:7]
        t.append((k + 1) * CHUNK * 1e-3)
        y.append(float(np.arctan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))))
    fit = fit_with_gain(np.array(t), (0.0, [(0.05, step)]), np.array(y))
    # identify's target: within 10 % and 3 ms of the loop it flies.
    assert fit.gain == pytest.approx(fitted.gain, rel=0.10)
    assert fit.tau_s == pytest.approx(fitted.tau_s, rel=0.10)
    assert abs(fit.dead_time_s - fitted.fit_dead_time_s) <= 0.003


def test_the_crazyflow_plant_refuses_what_it_does_not_model():
    with pytest.raises(ValueError, match="brings its own mass"):
        run_landing_firmware(V, "line", FlightConfig(), replace(_cfg("so_rpy", 0),
                                                                mass_scale=1.1))
