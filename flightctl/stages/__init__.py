"""The flight loop's stages, each behind a small interface, in the order a tick runs them:

    vehicle  telemetry -> the latency-compensated 12-state estimate   (:mod:`.vehicle`)
    deck     platform fixes -> the deck's preview over the horizon     (:mod:`.deck`)
    safety   both, with their ages -> a safety action and preflight     (:mod:`.safety`)
    mission  (flightctl.mission) the landing phases -> guidance
    command  guidance -> MPC -> setpoint -> safety override -> wire     (:mod:`.command`)

:mod:`.records` holds what they exchange with the outside (I/O protocols, the tick record).
"""
