"""What every command shares: the error line, the registry choices, parameter and path checks.

- :func:`fail`: the one way a command stops on bad input (one line on stderr,
  ``geosuction <command>: <message>``, exit 2 unless told otherwise).
- :class:`RegistryChoice`: a ``click.Choice`` that reads a registry (methods,
  detectors, segmenters) each time it is asked, so a method registered with
  :func:`geosuction.methods.register` is a choice of every command at once.
- :func:`load_params`: one reading of ``--config`` (a scoring TOML file or a
  cell file's ``[scoring]`` table) and of ``--param KEY=VALUE`` (VALUE in TOML
  value syntax), so every command accepts the same files and words and fails
  with the same messages, each naming the file or the option.
- :func:`check_outputs`: :func:`geosuction.io.check_output_paths` worded for
  the command line (device nodes, FIFOs and empty names refused before any work).
"""

from __future__ import annotations

import os
import sys
import tomllib
from collections.abc import Callable, Mapping
from typing import Any, NoReturn

import click

from ..batch import _one_line
from ..params import ScoringParams, params_from_mapping

__all__ = ["RegistryChoice", "check_outputs", "config_table", "detectors", "fail", "load_params",
           "workspace_from_options", "workspace_options",
           "method_choice", "method_list", "one_line", "param_mapping", "parse_param",
           "segmenters"]

#: The choice that runs every registered method.
ALL = "all"


def one_line(message: BaseException | str) -> str:
    """The first line of an exception's (or a message's) text; its type name when it has none."""
    return _one_line(message) if isinstance(message, BaseException) else \
        (str(message).splitlines() or [""])[0]


def fail(command: str, message: BaseException | str, code: int = 2) -> NoReturn:
    """Print ``geosuction <command>: <first line of message>`` on stderr and exit ``code``."""
    click.echo(f"geosuction {command}: {one_line(message)}", err=True)
    sys.exit(code)


class RegistryChoice(click.Choice):
    """A ``click.Choice`` over the keys of a registry, read when the option is parsed.

    Parameters
    ----------
    registry : mapping, or a function returning one
        ``geosuction.methods.METHODS``, or :func:`detectors` / :func:`segmenters` (a
        function, so that importing a command does not import the perception layer).
    extra : tuple of str
        Choices beyond the registry (``"all"``).
    """

    def __init__(self, registry: Mapping[str, Any] | Callable[[], Mapping[str, Any]],
                 extra: tuple[str, ...] = ()) -> None:
        self._registry = registry
        self._extra = tuple(extra)
        super().__init__(())

    @property  # type: ignore[override]
    def choices(self) -> tuple[str, ...]:
        registry = self._registry() if callable(self._registry) else self._registry
        return (*registry, *self._extra)

    @choices.setter
    def choices(self, value: Any) -> None:  # click.Choice.__init__ assigns it; the registry wins
        pass


def detectors() -> Mapping[str, Any]:
    """The detector registry (:data:`geosuction.perception.DETECTORS`)."""
    from ..perception.compose import DETECTORS

    return DETECTORS


def segmenters() -> Mapping[str, Any]:
    """The segmenter registry (:data:`geosuction.perception.SEGMENTERS`)."""
    from ..perception.compose import SEGMENTERS

    return SEGMENTERS


def method_choice(*, with_all: bool = False) -> RegistryChoice:
    """The ``--method`` choice: every registered method (and ``all``)."""
    from ..methods import METHODS

    return RegistryChoice(METHODS, (ALL,) if with_all else ())


def method_list(chosen: str | tuple[str, ...] | None) -> tuple[str, ...]:
    """The methods a ``--method`` value means: ``all`` / nothing is every registered one,
    in name order (the order ``score`` and ``evaluate`` print them)."""
    from ..methods import METHODS

    if chosen is None or chosen == ALL or chosen == ():
        return tuple(sorted(METHODS))
    return (chosen,) if isinstance(chosen, str) else tuple(chosen)


def config_table(path: str | os.PathLike[str] | None) -> dict[str, Any]:
    """The scoring parameters of a ``--config`` TOML file; {} without a file.

    Two kinds of file are read: a *scoring file*, whose top level holds scoring
    parameters (``cup_diameter_mm = 20``), and a *cell file* (``examples/cell.toml``),
    whose tables are those of :func:`geosuction.cell.load_cell_config` plus an
    optional ``[scoring]`` table. A cell file is checked as a cell (every command
    refuses a file that ``pick`` would refuse) and its ``[scoring]`` table returned.

    Raises ``ValueError`` naming the file when it is missing, not a regular file
    (a FIFO is refused, never waited on), too large, not UTF-8 TOML, or its
    ``scoring`` entry is not a table.
    """
    if path is None:
        return {}
    from ..cell.config import CELL_TABLES, cell_config_from_mapping, read_toml

    if not os.fspath(path):
        raise ValueError("--config: empty file name")
    data = read_toml(path, "config file")
    if not (("scoring" in data) or any(t in data for t in CELL_TABLES)):
        return data  # a scoring file
    table = data.get("scoring", {})
    if not isinstance(table, dict):
        raise ValueError(f"{path}: [scoring] must be a table")  # noqa: TRY004 - config input
    cell = {k: v for k, v in data.items() if k != "scoring"}
    if cell:
        try:
            cell_config_from_mapping(cell)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None
    return table


def parse_param(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` with VALUE in TOML value syntax (``20``, ``1.5``, ``true``, ``"a"``,
    ``[1, 2]``); a value that is not TOML is the bare word itself (``approach=normal``)."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise ValueError(f"--param must be KEY=VALUE, got {text!r}")
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()
    return key.strip(), parsed


def param_mapping(params_kv: tuple[str, ...]) -> dict[str, Any]:
    """``--param`` pairs as a mapping (later ones win); bad syntax raises ``ValueError``."""
    return dict(parse_param(t) for t in params_kv)


def load_params(base: ScoringParams, config: str | os.PathLike[str] | None,
                params_kv: tuple[str, ...] = (),
                overrides: Mapping[str, tuple[str, Any]] | None = None) -> ScoringParams:
    """``base``, then the ``--config`` file's parameters (:func:`config_table`), then each
    ``--param KEY=VALUE``, then the named options (``{key: (flag, value)}``, ``None``
    values skipped), all in user units.

    Every ``ValueError`` names where the bad value came from: the file, the
    ``--param`` text or the option's flag.
    """
    params = base
    table = config_table(config)
    if table:
        try:
            params = params_from_mapping(table, params)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{config}: {one_line(exc)}") from None
    for text in params_kv:
        key, value = parse_param(text)
        try:
            params = params_from_mapping({key: value}, params)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"--param {text}: {one_line(exc)}") from None
    for key, (flag, value) in (overrides or {}).items():
        if value is None:
            continue
        try:
            params = params_from_mapping({key: value}, params)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{flag} {value}: {one_line(exc)}") from None
    return params


def check_outputs(outputs: Mapping[str, str | os.PathLike[str] | None],
                  inputs: tuple[Any, ...] | list[Any] = (), *,
                  default_names: Mapping[str, str] | None = None) -> dict[str, Any]:
    """:func:`geosuction.io.check_output_paths` for the options of a command:
    ``{"--out": path}``; ``ValueError`` (one line naming the option) for an empty name,
    a device node or FIFO, an input, two outputs on one path, an unwritable directory."""
    from ..io import check_output_paths

    return check_output_paths(outputs, [p for p in inputs if p is not None],
                              default_names=default_names)


def _numbers(text: str, n: int, option: str) -> tuple[float, ...]:
    parts = [p for p in text.replace(" ", "").split(",") if p]
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise ValueError(f"{option} must be {n} comma-separated numbers, got {text!r}") from None
    if len(values) != n:
        raise ValueError(f"{option} must be {n} comma-separated numbers, got {text!r}")
    return values


def workspace_options(func: Callable[..., Any]) -> Callable[..., Any]:
    """``--roi``, ``--depth-range``, ``--workspace-box``, ``--workspace-frame`` (offline
    segmentation looks only there; see :func:`workspace_from_options`)."""
    options = [
        click.option("--workspace-frame", "ws_frame", type=click.Choice(["camera", "base"]),
                     default=None, help="Frame of --workspace-box (default camera; base needs "
                     "the frame's cam2base or a fixed camera's cell file)."),
        click.option("--workspace-box", "ws_box", metavar="X0,Y0,Z0,X1,Y1,Z1",
                     help="Offline segmentation looks only inside this box, millimetres."),
        click.option("--depth-range", "ws_depth", metavar="NEAR,FAR",
                     help="Offline segmentation looks only at depths NEAR..FAR, millimetres."),
        click.option("--roi", "ws_roi", metavar="U0,V0,U1,V1",
                     help="Offline segmentation looks only at pixel columns U0..U1-1, "
                     "rows V0..V1-1."),
    ]
    for option in options:
        func = option(func)
    return func


def background_depth(path: str | os.PathLike[str] | None) -> Any:
    """The (H, W) float32 depth of ``--background FILE`` (a frame ``.npz``), or None;
    ``ValueError`` naming the option and what is wrong."""
    if path is None:
        return None
    from ..io import read_frame

    try:
        return read_frame(path, rgb=False).depth_m
    except (ValueError, OSError) as exc:
        raise ValueError(f"--background {path}: {exc}") from None


def workspace_from_options(config: str | os.PathLike[str] | None, roi: str | None,
                           depth_range: str | None, box: str | None,
                           box_frame: str | None) -> Any:
    """The :class:`geosuction.workspace.Workspace` of the command line, or None.

    A cell file given as ``--config`` contributes its ``[workspace]`` table
    (``roi_px``, ``depth_range_m``, ``look_min_m``/``look_max_m``); each option
    replaces its part. ``ValueError`` names the option.
    """
    from ..workspace import Workspace

    base = None
    if config is not None:
        from ..cell.config import CELL_TABLES, cell_config_from_mapping, read_toml

        data = read_toml(config, "config file")
        cell = {k: v for k, v in data.items() if k != "scoring"}
        if any(t in data for t in CELL_TABLES) and cell:
            base = cell_config_from_mapping(cell).look_workspace()
    kw: dict[str, Any] = {} if base is None else {
        "roi_px": base.roi_px, "depth_range_m": base.depth_range_m, "box_min_m": base.box_min_m,
        "box_max_m": base.box_max_m, "box_frame": base.box_frame, "cam2base": base.cam2base}
    if roi is not None:
        kw["roi_px"] = _numbers(roi, 4, "--roi")
    if depth_range is not None:
        kw["depth_range_m"] = tuple(v / 1000.0 for v in _numbers(depth_range, 2, "--depth-range"))
    if box is not None:
        v = _numbers(box, 6, "--workspace-box")
        kw["box_min_m"] = tuple(x / 1000.0 for x in v[:3])
        kw["box_max_m"] = tuple(x / 1000.0 for x in v[3:])
        kw["cam2base"] = None if box_frame != "base" else kw.get("cam2base")
    if box_frame is not None:
        kw["box_frame"] = box_frame
    if not kw:
        return None
    try:
        return Workspace(**kw)
    except ValueError as exc:
        raise ValueError(f"workspace: {exc}") from None
