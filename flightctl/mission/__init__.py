"""The landing mission: a transition-table state machine stepped by a pure function.

Nothing here touches sockets, threads or clocks: loop time comes in with the inputs.
"""

from flightctl.mission.config import MissionConfig
from flightctl.mission.geometry import deck_frame_offset, horizontal_error, relative_speed
from flightctl.mission.machine import guidance_for, step, takeoff_guidance
from flightctl.mission.phases import AIRBORNE_PHASES, TERMINAL_PHASES, Demand, GuidanceMode, Phase
from flightctl.mission.state import (
    Guidance,
    MissionInputs,
    MissionState,
    Transition,
    initial_state,
)
from flightctl.mission.table import TRANSITIONS, Row

__all__ = [
    "AIRBORNE_PHASES",
    "TERMINAL_PHASES",
    "TRANSITIONS",
    "Demand",
    "Guidance",
    "GuidanceMode",
    "MissionConfig",
    "MissionInputs",
    "MissionState",
    "Phase",
    "Row",
    "Transition",
    "deck_frame_offset",
    "guidance_for",
    "horizontal_error",
    "initial_state",
    "relative_speed",
    "step",
    "takeoff_guidance",
]
