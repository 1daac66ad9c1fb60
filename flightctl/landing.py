"""What counts as a landing (the product's definition).

Success: at touchdown the drone's centre lies inside the 10 cm x 20 cm deck with a 1 cm margin,
relative vertical speed <= 0.5 m/s, relative horizontal speed <= 0.3 m/s, tilt <= 20 deg, and
it is still on the deck 1 s later.
"""

from __future__ import annotations

from typing import Any

MAX_VERTICAL_MPS = 0.5
MAX_HORIZONTAL_MPS = 0.3
MAX_TILT_DEG = 20.0


def judge_touchdown(td: dict[str, Any]) -> dict[str, Any]:
    """``td``: a touchdown record (surface, inside_deck, rel_speed_mps [h, v], tilt_deg,
    stayed). Returns {"success": bool, "checks": {name: bool}}."""
    h, v = td["rel_speed_mps"]
    checks = {
        "on_deck": td["surface"] == "deck" and bool(td["inside_deck"]),
        "vertical_speed": v <= MAX_VERTICAL_MPS,
        "horizontal_speed": h <= MAX_HORIZONTAL_MPS,
        "tilt": td["tilt_deg"] <= MAX_TILT_DEG,
        "stayed": td.get("stayed") is True,
    }
    return {"success": all(checks.values()), "checks": checks}
