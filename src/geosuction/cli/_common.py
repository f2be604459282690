"""Parameter loading shared by the commands that score: ``score``, ``export``, ``evaluate``.

One reading of a ``--config`` TOML file and of ``--param KEY=VALUE``, so every
command accepts the same files and words and fails with the same messages.
"""

from __future__ import annotations

import tomllib
from typing import Any

from ..params import ScoringParams, params_from_mapping

__all__ = ["config_table", "load_params", "parse_param"]


def config_table(path: str | None) -> dict[str, Any]:
    """The ``[scoring]`` table (or the top level) of a TOML file; {} without one.

    Raises ``ValueError`` naming the file when it is missing, not TOML, or its
    ``scoring`` entry is not a table.
    """
    if not path:
        return {}
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise ValueError(f"config file not found: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: invalid TOML ({exc})") from None
    table = data.get("scoring", data)
    if not isinstance(table, dict):
        raise ValueError(f"{path}: [scoring] must be a table")
    return table


def parse_param(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` with VALUE read as TOML (numbers, true/false, "strings"; bare words too)."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise ValueError(f"--param must be KEY=VALUE, got {text!r}")
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()
    return key.strip(), parsed


def load_params(base: ScoringParams, config: str | None, params_kv: tuple[str, ...] = (),
                overrides: dict[str, Any] | None = None) -> ScoringParams:
    """``base``, then the TOML file's table (:func:`config_table`), then ``--param KEY=VALUE``
    and the named ``overrides`` (``None`` values skipped), all in user units."""
    params = base
    if config:
        table = config_table(config)
        try:
            params = params_from_mapping(table, params)
        except ValueError as exc:
            raise ValueError(f"{config}: {exc}") from None
    given = dict(parse_param(t) for t in params_kv)
    given.update({k: v for k, v in (overrides or {}).items() if v is not None})
    return params_from_mapping(given, params) if given else params
