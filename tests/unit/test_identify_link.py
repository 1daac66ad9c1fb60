"""The over-the-link attitude-loop fit on synthetic steps with a known loop."""

from __future__ import annotations

import numpy as np
import pytest

from flightctl.errors import ConfigError
from flightctl.identify_link import fit_with_gain, load_attitude_loop, step_response


@pytest.mark.parametrize("phase_ms", [0.0, 3.0, 7.5])
def test_a_known_loop_is_recovered_whatever_the_sampling_phase(phase_ms: float) -> None:
    """Telemetry every 10 ms at an arbitrary phase to the command: the exact step response
    keeps the dead time from snapping to the sample grid."""
    switches = [(0.1, 0.17), (0.6, -0.17)]
    t = np.arange(0.0, 1.1, 0.01) + phase_ms / 1e3
    y = step_response(t, switches, 0.0, 0.13, 0.026, 1.0, 0.0)
    y = y + np.random.default_rng(1).normal(0.0, 5e-4, t.size)
    unity = fit_with_gain(t, (0.0, switches), y, free_gain=False)
    assert unity.tau_s == pytest.approx(0.13, rel=0.03)
    assert unity.dead_time_s == pytest.approx(0.026, abs=0.0015)
    free = fit_with_gain(t, (0.0, switches), 1.07 * y)
    assert free.gain == pytest.approx(1.07, rel=0.02)


def test_the_fit_file_is_checked_when_fly_loads_it(tmp_path) -> None:
    good = tmp_path / "a.json"
    good.write_text('{"tau_s": 0.13, "dead_time_s": 0.026}')
    assert load_attitude_loop(good) == {"tau_s": 0.13, "dead_time_s": 0.026, "gain": 1.0}
    free = tmp_path / "free.json"
    free.write_text('{"tau_s": 0.06, "dead_time_s": 0.019, "gain": 1.0, "with_gain": '
                    '{"tau_s": 0.049, "dead_time_s": 0.027, "gain": 0.93}}')
    assert load_attitude_loop(free) == {"tau_s": 0.049, "dead_time_s": 0.027, "gain": 0.93}
    bad = tmp_path / "b.json"
    bad.write_text('{"tau_s": 5.0, "dead_time_s": 0.026}')
    with pytest.raises(ConfigError, match="tau_s must be a number within"):
        load_attitude_loop(bad)
    with pytest.raises(ConfigError, match="not a flightctl identify file"):
        load_attitude_loop(tmp_path / "missing.json")
