"""Stop the arm and switch the vacuum off, whatever went wrong, then say what happened.

Every function that moves the robot runs inside one ``try`` whose handler
catches *everything* (``BaseException``: ur_rtde's ``RuntimeError``, a
``TimeoutError``, a dropped connection, a ``KeyboardInterrupt``, a bug) and
calls :func:`abort`: it reads what state the robot is in, sends the stop that
matches the motion last commanded (``stopL`` or ``stopJ``), switches the
vacuum off (reconnecting a dropped interface once if needed), and re-raises
with a report: an ``Exception`` becomes a :class:`RobotError` (the original
chained as its cause); a ``KeyboardInterrupt`` is re-raised as it is with the
report added as a note (``exc.__notes__``), so Ctrl-C still stops the program.
Each safe-stop action is tried on its own; a failure of one never skips the
other, and a failed vacuum-off says "switch it off by hand".
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NoReturn

from ...cell import CellConfig
from .safety import robot_state_problem

__all__ = ["Link", "PlanRefused", "RobotError", "abort", "make_safe"]

logger = logging.getLogger(__name__)


class RobotError(RuntimeError):
    """The robot stopped, faulted or could not be reached.

    The message says what happened and what was done about it ("motion
    stopped, vacuum off", or what failed). ``outcome`` is the
    :class:`~geosuction.adapters.ur.PickOutcome` of an aborted pick (status
    ``aborted``), else None; ``made_safe`` tells whether the safe stop was
    already tried.
    """

    def __init__(self, message: str, *, outcome: Any = None, made_safe: bool = False):
        super().__init__(message)
        self.outcome = outcome
        self.made_safe = made_safe


class PlanRefused(ValueError):
    """A plan or a command refused by the checks before anything of it was sent."""


@dataclass(eq=False)
class Link:
    """The three ur_rtde interfaces of one cell and what is being done with them.

    Mutable on purpose: the executor records what it is doing (``doing``,
    for the report), which stop matches the motion last sent (``stop``) and
    how many commands of the current plan went out (``plan_sent``), so the
    abort path knows what to undo.
    """

    control: Any
    receive: Any
    io: Any
    config: CellConfig
    sleep: Callable[[float], None] = time.sleep
    where: str = ""
    doing: str = "starting"
    stop: str = "stopL"
    plan_sent: int = 0

    def set_vacuum(self, on: bool) -> bool:
        """Send the vacuum output (``setStandardDigitalOut`` / ``setToolDigitalOut``)."""
        io = self.io
        setter = (io.setToolDigitalOut if self.config.vacuum_output_kind == "tool"
                  else io.setStandardDigitalOut)
        return bool(setter(self.config.vacuum_output, bool(on)))


def _connected(iface: Any) -> bool:
    try:
        return bool(iface.isConnected())
    except Exception:  # noqa: BLE001 - an unreadable link is a lost link
        return False


def _with_reconnect(iface: Any, call: Callable[[], Any]) -> Any:
    """``call()``; when it fails on a dropped interface, ``reconnect()`` once and retry."""
    try:
        return call()
    except Exception:
        if _connected(iface) or not iface.reconnect():
            raise
        return call()


def make_safe(link: Link) -> str:
    """Stop motion, then switch the vacuum off, each tried on its own; say what was done.

    Catches ``BaseException`` in each action, so a second Ctrl-C during the
    safe stop cannot skip the vacuum-off.
    """
    config, done = link.config, []
    decel = config.stop_joint_decel_rad_s2 if link.stop == "stopJ" else config.stop_decel_mps2
    try:
        _with_reconnect(link.control, lambda: getattr(link.control, link.stop)(decel))
        done.append("motion stopped")
    except BaseException as exc:  # noqa: BLE001 - report, never mask the original problem
        done.append(f"{link.stop} FAILED ({type(exc).__name__}: {exc}): check the arm")
    try:
        ok = _with_reconnect(link.io, lambda: link.set_vacuum(False))
        done.append("vacuum off" if ok else
                    "vacuum off refused by the controller: switch it off by hand")
    except BaseException as exc:  # noqa: BLE001
        done.append(f"vacuum off FAILED ({type(exc).__name__}: {exc}): switch it off by hand")
    return ", ".join(done)


def _describe(link: Link, exc: BaseException) -> str:
    if isinstance(exc, RobotError):
        return str(exc)  # found by our own checks; the message says where
    try:
        state = robot_state_problem(link.control, link.receive, link.io)
    except Exception as err:  # noqa: BLE001
        state = f"robot state unreadable ({type(err).__name__}: {err})"
    if isinstance(exc, KeyboardInterrupt):
        what = "interrupted (KeyboardInterrupt)"
    elif isinstance(exc, TimeoutError):
        what = f"timeout ({exc})"
    elif isinstance(exc, ConnectionError):
        what = f"connection error ({exc})"
    elif isinstance(exc, RuntimeError):
        what = f"ur_rtde error ({exc})"
    else:
        what = f"{type(exc).__name__} ({exc})"
    return f"{state + ': ' if state else ''}{what} while {link.doing}"


def abort(link: Link, exc: BaseException, *, outcome: Callable[[str], Any] | None = None,
          convert: bool = True) -> NoReturn:
    """Make the cell safe after ``exc`` and re-raise it, reported.

    Parameters
    ----------
    link : Link
    exc : BaseException
        What interrupted the work. An exception already made safe by an
        inner handler (``made_safe`` set) is re-raised untouched.
    outcome : callable, optional
        ``outcome(report)`` builds the value stored in ``RobotError.outcome``.
    convert : bool
        Turn an ``Exception`` into a :class:`RobotError` (True), or re-raise
        it as it is with the report as a note (False: the caller sorts
        camera and detector errors itself). ``KeyboardInterrupt`` and other
        non-``Exception`` signals are always re-raised as they are, noted.
    """
    if getattr(exc, "made_safe", False):  # an inner handler already stopped and reported
        raise exc
    cause = _describe(link, exc)
    report = f"{cause}; {make_safe(link)}"
    logger.error("%s", report)
    if convert and isinstance(exc, Exception):
        raise RobotError(report, outcome=None if outcome is None else outcome(report),
                         made_safe=True) from exc
    exc.add_note(report)
    exc.made_safe = True  # so an outer handler (run_cell around a pick) does not repeat it
    raise exc
