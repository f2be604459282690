"""In-memory stand-ins for ur_rtde 1.6's three interfaces, with fault injection.

``FakeControl`` / ``FakeReceive`` / ``FakeIO`` have the method names and
signatures of ``RTDEControlInterface`` / ``RTDEReceiveInterface`` /
``RTDEIOInterface`` (checked against the installed ur_rtde in
``test_ur.py``). They share one :class:`FakeRobot` that simulates a seal, no
seal, a seal lost in the lift, a contact during an asynchronous descent, a
lost connection and a protective stop, and logs every call:

- ``robot.calls``: commands and IO reads (moves, stops, setTcp, outputs, inputs),
  as ``(interface, method, args)``;
- ``robot.log``: every call, queries included, in order; the index of a call
  in it is its *call index*.

``FakeRobot(inject=(k, kind))`` makes call ``k`` fail with ``kind``:
``"runtime"`` (RuntimeError), ``"timeout"`` (TimeoutError), ``"disconnect"``
(ConnectionError, every interface disconnected until ``reconnect()``),
``"protective_stop"`` (the robot enters a protective stop at that call; a
motion command returns False) or ``"interrupt"`` (KeyboardInterrupt). A
failing motion command leaves the arm moving (the worst case: it started).
``robot.sleep``, ``robot.clock`` and ``robot.belt_speed`` are host-side calls
logged (and injectable) the same way.
"""

from __future__ import annotations

import math

FAULTS = ("runtime", "timeout", "disconnect", "protective_stop", "interrupt")
MOTION_METHODS = ("moveL", "moveJ_IK", "moveUntilContact")
COMMANDS = MOTION_METHODS + ("stopL", "stopJ", "setTcp", "setStandardDigitalOut",
                             "setToolDigitalOut", "getDigitalInState", "getStandardAnalogInput0",
                             "getStandardAnalogInput1")


class FakeRobot:
    """Shared state of a simulated UR controller."""

    def __init__(self, *, seals=(), fail_on=None, failure="protective_stop", drop_on_lift=False,
                 analog_sealed_v=4.0, analog_open_v=0.5, safety_limits_ok=True, ik_ok=True,
                 contact_after_polls=2, limit_after_polls=3, reconnects=True, inject=None,
                 clock_start=10.2):
        self.calls: list[tuple[str, str, tuple]] = []
        self.log: list[tuple[str, str, tuple]] = []
        self.seals = list(seals)  # one bool per vacuum-on; default True when exhausted
        self.fail_on = fail_on  # (method name, 0-based count of that method)
        self.failure = failure
        self.inject = inject  # (call index, fault kind)
        self.injected = None  # (index, method, kind) once the fault fired
        self.drop_on_lift = drop_on_lift
        self.connected = True
        self.reconnects = reconnects
        self.pstop = False
        self.estop = False
        self.safety_mode = 1
        self.tcp = [0.0, -0.5, 0.5, math.pi, 0.0, 0.0]
        self.tcp_offset = [0.0] * 6
        self.vacuum = False
        self.sealed = False
        self.moving = False
        self.async_running = False
        self.async_target = None
        self.polls = 0
        self.contact_after_polls = contact_after_polls  # None: no contact ever
        self.limit_after_polls = limit_after_polls
        self.analog = (analog_sealed_v, analog_open_v)
        self.counts: dict[str, int] = {}
        self.safety_limits_ok = safety_limits_ok
        self.ik_ok = ik_ok
        self.now = clock_start

    # -- bookkeeping and faults ------------------------------------------------------

    def enter(self, iface, method, *args):
        """Log a call; fire an injected fault or a ``fail_on`` failure. True: refuse the command."""
        k = len(self.log)
        self.log.append((iface, method, args))
        if method in COMMANDS:
            self.calls.append((iface, method, args))
        n = self.counts.get(method, 0)
        self.counts[method] = n + 1
        if self.inject is not None and self.inject[0] == k:
            self.injected = (k, method, self.inject[1])
            return self._fault(self.inject[1], method)
        if self.fail_on == (method, n):
            if self.failure == "protective_stop":
                self._protective_stop()
                return True
            if self.failure == "disconnect":
                self.connected = False
                raise RuntimeError("RTDE control script is not running")
            if self.failure == "interrupt":
                raise KeyboardInterrupt
        return False

    def _protective_stop(self):
        self.pstop = True
        self.safety_mode = 3
        self.moving = False
        self.async_running = False

    def _fault(self, kind, method):
        if kind == "protective_stop":
            self._protective_stop()
            return method in MOTION_METHODS
        if method in MOTION_METHODS:
            self.moving = True  # the worst case: the command started before the link failed
        if kind == "runtime":
            raise RuntimeError(f"injected ur_rtde error in {method}")
        if kind == "timeout":
            raise TimeoutError(f"injected timeout in {method}")
        if kind == "disconnect":
            self.connected = False
            raise ConnectionError(f"injected disconnect in {method}")
        if kind == "interrupt":
            raise KeyboardInterrupt
        raise AssertionError(kind)

    def require_link(self):
        if not self.connected:
            raise RuntimeError("RTDE interface is not connected")

    def moves(self):
        return [c for c in self.calls if c[1] in MOTION_METHODS]

    def names(self):
        return [c[1] for c in self.calls]

    # -- host-side calls -----------------------------------------------------------

    def sleep(self, seconds):
        self.enter("host", "sleep", seconds)

    def clock(self):
        self.enter("host", "clock")
        return self.now

    def belt_speed(self):
        self.enter("host", "belt_speed")
        return 0.05


class _Status:
    def __init__(self, running):
        self.running = running

    def isAsyncOperationRunning(self):
        return self.running


class FakeControl:
    def __init__(self, robot: FakeRobot):
        self.r = robot

    def _motion_ok(self):
        return self.r.connected and not self.r.pstop and not self.r.estop

    def moveL(self, pose, speed=0.25, acceleration=1.2, asynchronous=False):
        r = self.r
        if r.enter("control", "moveL", list(pose), speed, acceleration, asynchronous):
            return False
        r.require_link()
        if not self._motion_ok():
            return False
        if asynchronous:
            r.moving, r.async_running, r.async_target, r.polls = True, True, list(pose), 0
            return True
        r.tcp = list(pose)
        r.moving = False
        if r.drop_on_lift and r.vacuum and r.counts["moveL"] >= 3:
            r.sealed = False
        return True

    def moveJ_IK(self, pose, speed=1.05, acceleration=1.4, asynchronous=False):
        r = self.r
        if r.enter("control", "moveJ_IK", list(pose), speed, acceleration, asynchronous):
            return False
        r.require_link()
        if not self._motion_ok():
            return False
        r.tcp = list(pose)
        r.moving = False
        return True

    def moveUntilContact(self, xd, direction=[0.0] * 6, acceleration=1.2):  # noqa: B006 - ur_rtde's
        raise AssertionError("moveUntilContact has no travel limit: geosuction never sends it")

    def stopL(self, a=10.0, asynchronous=False):
        self.r.enter("control", "stopL", a, asynchronous)
        self.r.require_link()
        self.r.moving = self.r.async_running = False

    def stopJ(self, a=2.0, asynchronous=False):
        self.r.enter("control", "stopJ", a, asynchronous)
        self.r.require_link()
        self.r.moving = self.r.async_running = False

    def toolContact(self, direction):
        r = self.r
        r.enter("control", "toolContact", list(direction))
        r.require_link()
        if not r.async_running:
            return 0
        r.polls += 1
        if r.contact_after_polls is not None and r.polls >= r.contact_after_polls:
            return 3
        if r.polls >= r.limit_after_polls:
            r.tcp, r.moving, r.async_running = list(r.async_target), False, False
        return 0

    def getAsyncOperationProgressEx(self):
        self.r.enter("control", "getAsyncOperationProgressEx")
        self.r.require_link()
        return _Status(self.r.async_running)

    def isConnected(self):
        self.r.enter("control", "isConnected")
        return self.r.connected

    def reconnect(self):
        self.r.enter("control", "reconnect")
        if self.r.reconnects:
            self.r.connected = True
        return self.r.reconnects

    def setTcp(self, tcp_offset):
        self.r.enter("control", "setTcp", list(tcp_offset))
        self.r.require_link()
        self.r.tcp_offset = list(tcp_offset)
        return True

    def isPoseWithinSafetyLimits(self, pose):
        self.r.enter("control", "isPoseWithinSafetyLimits", list(pose))
        self.r.require_link()
        return self.r.safety_limits_ok

    def getInverseKinematicsHasSolution(self, x, qnear=[], max_position_error=1e-10,  # noqa: B006
                                        max_orientation_error=1e-10):
        self.r.enter("control", "getInverseKinematicsHasSolution", list(x))
        self.r.require_link()
        return self.r.ik_ok


class FakeReceive:
    def __init__(self, robot: FakeRobot):
        self.r = robot

    def isConnected(self):
        self.r.enter("receive", "isConnected")
        return self.r.connected

    def reconnect(self):
        self.r.enter("receive", "reconnect")
        if self.r.reconnects:
            self.r.connected = True
        return self.r.reconnects

    def isProtectiveStopped(self):
        self.r.enter("receive", "isProtectiveStopped")
        return self.r.pstop

    def isEmergencyStopped(self):
        self.r.enter("receive", "isEmergencyStopped")
        return self.r.estop

    def getSafetyMode(self):
        self.r.enter("receive", "getSafetyMode")
        return self.r.safety_mode

    def getActualTCPPose(self):
        self.r.enter("receive", "getActualTCPPose")
        return list(self.r.tcp)

    def getDigitalInState(self, input_id):
        self.r.enter("receive", "getDigitalInState", input_id)
        self.r.require_link()
        return self.r.vacuum and self.r.sealed

    def getStandardAnalogInput0(self):
        self.r.enter("receive", "getStandardAnalogInput0")
        return self.r.analog[0] if (self.r.vacuum and self.r.sealed) else self.r.analog[1]

    def getStandardAnalogInput1(self):
        self.r.enter("receive", "getStandardAnalogInput1")
        return self.r.analog[0] if (self.r.vacuum and self.r.sealed) else self.r.analog[1]


class FakeIO:
    def __init__(self, robot: FakeRobot):
        self.r = robot

    def isConnected(self):
        self.r.enter("io", "isConnected")
        return self.r.connected

    def reconnect(self):
        self.r.enter("io", "reconnect")
        if self.r.reconnects:
            self.r.connected = True
        return self.r.reconnects

    def _set(self, method, output_id, signal_level):
        r = self.r
        refused = r.enter("io", method, output_id, signal_level)
        r.require_link()
        if refused:
            return False
        if signal_level and not r.vacuum:
            r.sealed = r.seals.pop(0) if r.seals else True
        r.vacuum = bool(signal_level)
        if not signal_level:
            r.sealed = False
        return True

    def setStandardDigitalOut(self, output_id, signal_level):
        return self._set("setStandardDigitalOut", output_id, signal_level)

    def setToolDigitalOut(self, output_id, signal_level):
        return self._set("setToolDigitalOut", output_id, signal_level)


def interfaces(robot):
    return FakeControl(robot), FakeReceive(robot), FakeIO(robot)
