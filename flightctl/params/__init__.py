"""Firmware parameter files: cflib's persistent_param_state YAML (version '1').

``file`` is the one parser and validator of these files (pure, no cflib: the SITL uses it at
boot too); ``ops`` reads, writes, stores and compares them against a connected cflib
``Crazyflie`` (``verify_params`` is what a preflight calls); ``session`` opens a link with a
deadline; ``cli`` is the ``flightctl params pull|push|diff|verify`` subcommand.
"""
