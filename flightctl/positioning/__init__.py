"""Where the drone's and the deck's positions come from besides the Crazyflie's own decks and
the MAVLink beacon: motion capture (:mod:`flightctl.positioning.mocap`), forwarded to the
Crazyflie as external pose (:mod:`flightctl.positioning.extpos`) or read as the platform
source (:mod:`flightctl.positioning.deck`)."""
