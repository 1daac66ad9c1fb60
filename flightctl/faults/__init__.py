"""Fault scenarios: ``flightctl faults`` runs each on the SITL and judges the outcome.

:mod:`flightctl.faults.inject` (ground-station compute faults, imported by the flight loop) is
kept free of heavy imports; the scenario table, runner and CLI live beside it.
"""
