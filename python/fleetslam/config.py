"""Configs: the engine's defaults, a user's TOML over them, and command-line overrides.

The defaults live in one place, the engine (`fleetslam config` prints them); this
module only layers a file and flags on top and writes the result back as TOML.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Dict, Optional

from fleetslam import _native

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ConfigError = _native.ConfigError


def default_config_toml() -> str:
    return _native.default_config_toml()


def printed_defaults() -> str:
    """The defaults as `fleetslam config` prints them, to edit: `[filter] particles`
    commented out, since its default depends on the command (`TEAM_PARTICLES`) and a
    copy that set it would set it for every command."""
    text = default_config_toml()
    one = parse_toml(text)["filter"]["particles"]
    line = f"particles = {one}\n"
    note = (f"# particles = {one} for one robot (map, a team of one), {TEAM_PARTICLES} for a team of two or more (team, node, demo);\n"
            "# a value here is used by every command\n# " + line)
    assert text.count(line) == 1, "the engine's defaults name [filter] particles once"
    return text.replace(line, note)


def to_toml(config: Dict[str, Dict[str, Any]]) -> str:
    """Writes a config of flat sections (numbers, booleans, strings, and lists of them) as TOML."""

    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        raise TypeError(f"config values must be numbers, booleans, strings or lists of them, not {type(v).__name__}")

    lines = []
    for section, fields in config.items():
        lines.append(f"[{section}]")
        lines.extend(f"{k} = {value(v)}" for k, v in fields.items())
        lines.append("")
    return "\n".join(lines)


# A team's particles each hold every robot's pose, and every robot's update resamples
# them all, so each robot keeps fewer distinct hypotheses than it would alone: ACES
# cut into 2 robots bent at 1 seed in 14 at 30 particles, 2 at 45, none at 60
# (docs/team.md, "Particles"). A team of one robot is one robot and keeps 30.
TEAM_PARTICLES = 60


def team_defaults(robots: Optional[int] = None) -> Dict[str, Dict[str, Any]]:
    """The team commands' own defaults (`load_config`'s `defaults`) for a team of
    `robots` robots; None: a team whose robots are not known yet (a node's)."""
    return {} if robots is not None and robots < 2 else {"filter": {"particles": TEAM_PARTICLES}}


def load_config(
    path: Optional[Path] = None,
    overrides: Optional[Dict[str, Dict[str, Any]]] = None,
    defaults: Optional[Dict[str, Dict[str, Any]]] = None,
) -> str:
    """The complete config as TOML: the engine's defaults, then a command's own
    `defaults`, then the file at `path`, then `overrides` (each {section: {field:
    value}}). Raises ConfigError naming the file, section and field."""
    source = str(path) if path is not None else "defaults"
    user: Dict[str, Dict[str, Any]] = {section: dict(fields) for section, fields in (defaults or {}).items()}
    if path is not None:
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as e:
            raise ConfigError(f"{path}: cannot read the config: {e.strerror or e}") from None
        except UnicodeDecodeError:
            raise ConfigError(f"{path}: the config is not UTF-8 text") from None
        # The engine parses first, so TOML errors come with its line and column.
        _native.resolve_config(text, source)
        for section, fields in tomllib.loads(text).items():
            user.setdefault(section, {}).update(fields)
    for section, fields in (overrides or {}).items():
        for key, v in fields.items():
            if v is not None:
                user.setdefault(section, {})[key] = v
    return _native.resolve_config(to_toml(user), source)


def parse_toml(text: str) -> Dict[str, Any]:
    return tomllib.loads(text)
