"""Flight logs: the per-tick recorder and its reader."""
