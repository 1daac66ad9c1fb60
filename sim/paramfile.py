"""Read a firmware_params file (cflib's persistent_param_state YAML, version '1') for the SITL
to apply at boot, with errors naming the file and the key."""

from __future__ import annotations

from pathlib import Path

import yaml

from flightctl.errors import ConfigError


def read_stored_params(path: str | Path) -> dict[str, float]:
    """{group.name: stored value} for every entry with ``is_stored: true``."""
    p = Path(path)
    try:
        doc = yaml.safe_load(p.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"{p}: cannot read param file: {exc}") from exc
    if not isinstance(doc, dict):
        raise ConfigError(f"{p}: expected a mapping at the top level")
    if doc.get("type") != "persistent_param_state":
        raise ConfigError(f"{p}: key 'type' must be 'persistent_param_state'")
    if doc.get("version") != "1":
        raise ConfigError(f"{p}: key 'version' must be the string '1', got {doc.get('version')!r}")
    params = doc.get("params")
    if not isinstance(params, dict):
        raise ConfigError(f"{p}: key 'params' must be a mapping of group.name entries")
    out: dict[str, float] = {}
    for name, entry in params.items():
        if not isinstance(name, str) or name.count(".") != 1:
            raise ConfigError(f"{p}: params key {name!r} is not 'group.name'")
        if not isinstance(entry, dict) or "is_stored" not in entry:
            raise ConfigError(f"{p}: params.{name} needs is_stored / stored_value")
        if entry["is_stored"]:
            value = entry.get("stored_value")
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ConfigError(f"{p}: params.{name}.stored_value must be a number")
            out[name] = float(value)
    return out
