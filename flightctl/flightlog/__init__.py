"""Flight logs: the crash-safe MCAP recorder, its reader, export, report and plots."""

from flightctl.flightlog.recorder import FlightRecorder, load_dataframe, open_log, read_log

__all__ = ["FlightRecorder", "load_dataframe", "open_log", "read_log"]
