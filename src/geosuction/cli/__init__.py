"""The ``geosuction`` command line: a click group whose subcommands load lazily.

Each subcommand lives in its own module and is imported only when it runs, so
``geosuction score`` never imports an optional extra. Results go to stdout
(a table, or JSON lines with ``--json``); diagnostics to stderr, through
:mod:`logging` (configured here and nowhere in the library): ``-q/--quiet``
shows errors only, the default shows warnings, ``-v`` adds info (such as the
``.npz`` keys a frame file had that the schema does not know), ``-vv`` debug.
The options work before the subcommand (``geosuction -v score ...``) and, for
``score`` and ``detect``, after it.

Exit codes, the same for every command:

==== =====================================================================
0    success: a confident grasp for at least one object (``score``), objects
     found (``detect``), a pick made (``pick``, ``run``), the job done
1    ran, but nothing found: no grasp, no object, no pick
2    bad input or usage: one line on stderr naming the file and the problem
     (other files of a batch are still processed, then the exit is 2); a
     missing extra; an output that cannot be written (checked before any work)
3    ``score`` only: grasps, but every one a below-threshold *fallback*
     (a robot should not act on them without asking)
130  interrupted (Ctrl-C); every finished frame of ``score --out *.jsonl`` is kept
141  ``score`` only: standard output was closed by its reader (``| head``) and
     there is no ``--out``, so the run stopped (141 = 128 + SIGPIPE, what a shell
     reports for a process the closed pipe killed). With ``--out`` the run goes
     on, the file gets every frame, nothing more is printed, and the exit code
     is that of the whole run (0, 1, 2 or 3); one line on stderr says so.
==== =====================================================================

Credentials: only the Gemini detector needs one, read from the environment
(``GEMINI_API_KEY``, else ``GOOGLE_API_KEY``); never from an option. A Dask
scheduler with TLS (``score --scheduler tls://...``) takes its certificates
from Dask's configuration (``~/.config/dask/*.yaml`` or
``DASK_DISTRIBUTED__COMM__TLS__*``). Shell completion:
``eval "$(_GEOSUCTION_COMPLETE=bash_source geosuction)"`` (``zsh_source``,
``fish_source``; see the README).
"""

from __future__ import annotations

import importlib
import logging
import sys
import time
from typing import Callable

import click

from .. import __version__

__all__ = ["main", "cli", "configure_logging", "verbosity_options", "Progress", "EXIT"]

#: Exit codes (see the module docstring).
EXIT = {"ok": 0, "nothing": 1, "bad_input": 2, "fallback_only": 3, "interrupted": 130,
        "stdout_closed": 141}

#: command name -> "module:attribute" below geosuction.cli
COMMANDS = {
    "score": "score:score",
    "detect": "detect:detect",
    "experiment": "experiment:experiment",
    "export": "export:export",
    "capture": "hardware:capture",
    "pick": "hardware:pick",
    "run": "hardware:run",
    "evaluate": "evaluate:evaluate",
}

HELP = {
    "score": "Score saved frames: one suction grasp per object.",
    "detect": "Detect objects from a text prompt and write a frame with masks.",
    "experiment": "Run the paper's experiments on synthetic scenes.",
    "export": "Export grasps for peer evaluation toolkits.",
    "capture": "Capture frames or a recording from a RealSense camera.",
    "pick": "Execute a suction pick on a UR robot (or print the plan).",
    "run": "Closed loop: capture, detect, score, pick.",
    "evaluate": "Judge the picks on real frames with an independent seal check.",
}

#: The distributions ``--version`` reports beside geosuction's.
VERSION_OF = ("numpy", "scipy", "opencv-python-headless", "click", "numba", "zlib-ng")

#: How ``--version``'s help names them (``opencv-python-headless`` is OpenCV).
_VERSION_NAMES = {"opencv-python-headless": "OpenCV"}

#: ``--version``'s help, naming every distribution it prints (from :data:`VERSION_OF`).
VERSION_HELP = ("Show the version, and those of Python, "
                + ", ".join(_VERSION_NAMES.get(d, d) for d in VERSION_OF[:-1])
                + f" and {_VERSION_NAMES.get(VERSION_OF[-1], VERSION_OF[-1])}.")

LOGGER = "geosuction"
_VERBOSITY_LEVELS = {-1: logging.ERROR, 0: logging.WARNING, 1: logging.INFO}


class _EchoHandler(logging.Handler):
    """Log records to click's current stderr (so CliRunner captures them), one line each,
    clearing a progress bar first."""

    def __init__(self) -> None:
        super().__init__()
        self.progress: Progress | None = None

    def emit(self, record: logging.LogRecord) -> None:
        try:
            if self.progress is not None:
                self.progress.clear()
            click.echo(self.format(record), err=True)
        except Exception:  # noqa: BLE001 - logging must never raise (logging.Handler's rule)
            self.handleError(record)


def _handler() -> _EchoHandler | None:
    return next((h for h in logging.getLogger(LOGGER).handlers if isinstance(h, _EchoHandler)),
                None)


def configure_logging(verbosity: int = 0) -> Callable[[], None]:
    """Send the ``geosuction`` loggers to stderr at ``verbosity`` (-1 quiet ... 2 debug).

    Returns a function that restores the logger as it was (CliRunner tests run
    many commands in one process).
    """
    log = logging.getLogger(LOGGER)
    old_level = log.level
    old = _handler()
    handler = _EchoHandler()
    if old is not None:
        log.removeHandler(old)
    log.addHandler(handler)
    _set_verbosity(verbosity)

    def restore() -> None:
        log.removeHandler(handler)
        if old is not None:
            log.addHandler(old)
        log.setLevel(old_level)

    return restore


def _set_verbosity(verbosity: int) -> None:
    log = logging.getLogger(LOGGER)
    log.setLevel(_VERBOSITY_LEVELS.get(verbosity, logging.DEBUG))
    handler = _handler()
    if handler is not None:
        fmt = "%(message)s" if verbosity < 2 else "%(levelname)s %(name)s: %(message)s"
        handler.setFormatter(logging.Formatter(fmt))


def _quiet_option(ctx: click.Context, param: click.Parameter, value: bool) -> None:
    if value:
        _apply_verbosity(ctx, -1)


def _verbose_option(ctx: click.Context, param: click.Parameter, value: int) -> None:
    if value:
        _apply_verbosity(ctx, value)


def _apply_verbosity(ctx: click.Context, verbosity: int) -> None:
    if _handler() is None:  # a command invoked on its own, not through the group
        ctx.call_on_close(configure_logging(verbosity))
    else:
        _set_verbosity(verbosity)


def verbosity_options(func: Callable) -> Callable:
    """``-q/--quiet`` and ``-v/--verbose`` on a command (they also work before it)."""
    func = click.option("-v", "--verbose", count=True, expose_value=False, callback=_verbose_option,
                        help="More diagnostics on stderr (-v info, -vv debug).")(func)
    return click.option("-q", "--quiet", is_flag=True, expose_value=False, callback=_quiet_option,
                        help="Errors only on stderr (no warnings, no progress bar).")(func)


class Progress:
    """A one-line progress bar on stderr counting frames, with throughput and ETA.

    Off unless ``enabled`` (the CLI enables it only when stderr is a terminal and
    neither ``--no-progress`` nor ``--quiet`` is given). ``total`` may be None
    (a recording: the count is not known in advance); the ETA is then omitted.
    """

    def __init__(self, total: int | None, *, enabled: bool, label: str = "scoring",
                 min_interval_s: float = 0.1):
        self.total = total
        self.enabled = enabled
        self.label = label
        self.done = 0
        self.scored = 0
        self._t0 = time.perf_counter()
        self._last = 0.0
        self._shown = False
        self._min_interval = min_interval_s
        handler = _handler()
        if enabled and handler is not None:
            handler.progress = self

    def advance(self, *, scored: bool = True) -> None:
        """One more frame (``scored=False``: skipped, e.g. already in the results file)."""
        self.done += 1
        self.scored += scored
        now = time.perf_counter()
        if self.enabled and (now - self._last >= self._min_interval or self.done == self.total):
            self._last = now
            self._draw(now)

    def line(self, now: float | None = None) -> str:
        elapsed = max((now or time.perf_counter()) - self._t0, 1e-9)
        rate = self.scored / elapsed
        count = f"{self.done}/{self.total}" if self.total is not None else f"{self.done}"
        text = f"{self.label} {count} frames  {rate:.2f} frames/s"
        if self.total is not None and rate > 0 and self.done < self.total:
            eta = int(round((self.total - self.done) / rate))
            text += f"  ETA {eta // 3600:d}:{eta // 60 % 60:02d}:{eta % 60:02d}"
        return text

    def _draw(self, now: float) -> None:
        click.echo("\r\x1b[K" + self.line(now), nl=False, err=True)
        self._shown = True

    def clear(self) -> None:
        """Erase the bar (before a log line); the next frame redraws it."""
        if self._shown:
            click.echo("\r\x1b[K", nl=False, err=True)
            self._shown = False

    def close(self) -> None:
        if self._shown:
            click.echo("", err=True)
            self._shown = False
        handler = _handler()
        if handler is not None and handler.progress is self:
            handler.progress = None


class LazyGroup(click.Group):
    """A group that imports a subcommand's module only when it is invoked."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(COMMANDS)

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        target = COMMANDS.get(name)
        if target is None:
            return None
        module_name, attr = target.split(":")
        try:
            module = importlib.import_module(f"{__name__}.{module_name}")
        except ModuleNotFoundError as exc:
            if exc.name and exc.name.startswith(f"{__name__}.{module_name}"):
                return _unavailable(name, "not implemented in this version")
            raise
        return getattr(module, attr)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(name, HELP.get(name, "")) for name in self.list_commands(ctx)]
        with formatter.section("Commands"):
            formatter.write_dl(rows)


def _unavailable(name: str, why: str) -> click.Command:
    @click.command(name=name, help=f"({why})")
    def command() -> None:
        from ._common import fail

        fail(name, why)

    return command


def versions() -> dict[str, str]:
    """geosuction's version, Python's and those of the core dependencies."""
    from importlib.metadata import PackageNotFoundError, version

    found = {"geosuction": __version__, "python": sys.version.split()[0]}
    for dist in VERSION_OF:
        try:
            found[dist] = version(dist)
        except PackageNotFoundError:
            found[dist] = "not installed"
    return found


def _print_version(ctx: click.Context, param: click.Parameter, value: bool) -> None:
    if not value or ctx.resilient_parsing:
        return
    found = versions()
    click.echo(f"geosuction {found.pop('geosuction')}")
    for name, v in found.items():
        click.echo(f"  {name} {v}")
    ctx.exit(0)


GROUP_HELP = """Training-free suction grasp detection on RGB-D frames.

\b
Exit codes (every command): 0 success, 1 nothing found, 2 bad input or
usage (one line on stderr), 3 score: only fallback grasps, 130 interrupted,
141 score: stdout closed (| head) and no --out to finish.

\b
Credentials: only the Gemini detector needs one, from the environment
(GEMINI_API_KEY, else GOOGLE_API_KEY), never from an option. A TLS Dask
scheduler takes its certificates from Dask's own configuration.

\b
Shell completion (bash; zsh_source / fish_source likewise):
  eval "$(_GEOSUCTION_COMPLETE=bash_source geosuction)"
"""


@click.group(cls=LazyGroup, help=GROUP_HELP,
             context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--version", is_flag=True, expose_value=False, is_eager=True,
              callback=_print_version,
              help=VERSION_HELP)
@click.option("-q", "--quiet", is_flag=True, help="Errors only on stderr.")
@click.option("-v", "--verbose", count=True, help="More diagnostics on stderr (-v, -vv).")
@click.pass_context
def cli(ctx: click.Context, quiet: bool, verbose: int) -> None:
    ctx.call_on_close(configure_logging(-1 if quiet else verbose))


def main() -> None:
    """Console-script entry point."""
    cli(prog_name="geosuction")
