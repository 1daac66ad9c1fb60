from pathlib import Path

import pytest

from tests.starved_host import (
    pytest_collection_modifyitems as starved_host_items,
)
from tests.starved_host import (
    pytest_sessionfinish,
    pytest_terminal_summary,
)

__all__ = ["pytest_collection_modifyitems", "pytest_sessionfinish", "pytest_terminal_summary"]

# Modules whose tests start real-time SITL worlds (real cflib or pymavlink over loopback),
# and modules slower than a quick check wants (lock-step batches, wheel builds, crazyflow).
SITL_MODULES = frozenset({"test_sitl", "test_flight", "test_crash_safety", "test_identify",
                          "test_log_record", "test_params", "test_preflight", "test_faults",
                          "test_log_bench", "test_fuzz_crtp", "test_real_firmware", "test_align",
                          "test_mocap", "test_live_view"})
SLOW_MODULES = frozenset({"test_mc", "test_packaging", "test_crazyflow", "test_lockstep_logs",
                          "test_determinism", "test_lockstep"})


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        module = Path(str(item.fspath)).stem
        if module in SITL_MODULES:
            item.add_marker(pytest.mark.sitl)
        if module in SLOW_MODULES:
            item.add_marker(pytest.mark.slow)
    starved_host_items(items)

DATA = Path(__file__).parent / "data"


@pytest.fixture
def data_dir() -> Path:
    return DATA
