"""The enumerations of the landing mission: its phases, the safety demand and the guidance mode."""

from __future__ import annotations

from enum import Enum


class Phase(Enum):
    """A phase of the landing mission."""

    PREFLIGHT = "preflight"
    """On the ground, motors off, waiting for the preflight checks to pass."""
    TAKEOFF = "takeoff"
    """Climb straight up at the take-off point to the hover height above the deck surface."""
    APPROACH = "approach"
    """Track the moving deck at the hover height until the descent gates hold."""
    DESCEND = "descend"
    """Track the deck while the height above it ramps down at the descent rate."""
    TOUCHDOWN = "touchdown"
    """Just above or on the deck: motors at idle thrust, level attitude, then stop."""
    LANDED = "landed"
    """Terminal: on the deck (or the floor), motors stopped."""
    ABORT = "abort"
    """The descent went wrong: climb back to the hover height over the deck, then re-approach."""
    LAND_IN_PLACE = "land_in_place"
    """Give up on the deck: hold the horizontal position and descend slowly to the floor."""
    STOPPED = "stopped"
    """Terminal: motors cut (safety stop, operator stop or preflight timeout)."""


AIRBORNE_PHASES: frozenset[Phase] = frozenset({
    Phase.TAKEOFF, Phase.APPROACH, Phase.DESCEND, Phase.TOUCHDOWN, Phase.ABORT,
    Phase.LAND_IN_PLACE,
})
"""The phases in which the motors may be running."""

TERMINAL_PHASES: frozenset[Phase] = frozenset({Phase.LANDED, Phase.STOPPED})
"""The phases that are never left."""


class Demand(Enum):
    """What the safety monitor asks of the mission; the value is the severity rank."""

    NONE = 0
    """Carry on."""
    HOLD = 1
    """Freeze the phase and hold the vehicle's current world position until the cause clears."""
    LAND_IN_PLACE = 2
    """Stop the mission and descend to the floor where the vehicle is."""
    STOP = 3
    """Cut the motors now."""


class GuidanceMode(Enum):
    """How the controller should interpret a :class:`~flightctl.mission.state.Guidance`."""

    IDLE = "idle"
    """Motors off / not flying (PREFLIGHT, LANDED, STOPPED)."""
    HOLD_POINT = "hold_point"
    """Hold the fixed world point ``target_m``."""
    TRACK_DECK = "track_deck"
    """Track the moving deck: ``target_m`` is the deck centre plus the height offset."""
    MOTORS_IDLE = "motors_idle"
    """TOUCHDOWN: command idle thrust and a level attitude."""
    STOP = "stop"
    """Cut the motors now."""
