"""Suction picks on a Universal Robots arm (UR10e in the paper) through ur_rtde.

Needs the ``ur`` extra for a real robot (``pip install 'geosuction[ur]'``,
which brings ``ur-rtde``); planning, dry runs and the pose math need only
numpy and scipy. Every function that moves the robot takes the three ur_rtde
interface objects as arguments, so tests pass in-memory stand-ins;
:func:`connect` makes the real ones.

One module per responsibility:

- :mod:`.kinematics`: grasp -> TCP pose, the tool frame, approach tilt, belt shift;
- :mod:`.safety`: the checks every motion command passes, at planning time
  and again right before it is sent; the robot-state check;
- :mod:`.planning`: :class:`PickPlan`, :func:`plan_pick`, :func:`plan_object`,
  :func:`format_plans` (pure, no robot);
- :mod:`.failsafe`: the safe stop (stop motion, vacuum off) and the report;
- :mod:`.execution`: :func:`connect`, :func:`execute_plan`, :func:`move_to`,
  :func:`pick_object`;
- :mod:`.loop`: :func:`run_cell`, :func:`scene_changed`;
- :mod:`.service`: what the hardware CLI calls (imported on its own).

The flow for one object: :func:`plan_pick` turns a
:class:`~geosuction.result.Grasp` into a :class:`PickPlan` (the grasp in the
base frame, the TCP with tool z along the approach, moved along the belt in
conveyor mode, the pre-grasp standoff, descent, vacuum, dwell, seal check,
lift, drop-off and return), or refuses it with a reason;
:func:`execute_plan` re-checks and runs it; :func:`pick_object` tries the
object's ranked candidates in turn, inside one fail-safe ``try``.
"""

from .execution import Attempt, PickOutcome, connect, execute_plan, move_to, pick_object, prepare_robot
from .failsafe import PlanRefused, RobotError, make_safe
from .kinematics import DOWN, approach_tilt_rad, conveyor_shift, grasp_to_tcp, tool_orientation
from .loop import run_cell, scene_changed
from .planning import PickPlan, Step, candidates, format_plans, plan_object, plan_pick
from .safety import (
    MOTIONS,
    SAFETY_MODES,
    check_motion_poses,
    controller_problem,
    motion_problem,
    pose_problem,
    robot_state_problem,
)

__all__ = [
    "DOWN",
    "MOTIONS",
    "SAFETY_MODES",
    "Attempt",
    "PickOutcome",
    "PickPlan",
    "PlanRefused",
    "RobotError",
    "Step",
    "approach_tilt_rad",
    "candidates",
    "check_motion_poses",
    "connect",
    "controller_problem",
    "conveyor_shift",
    "execute_plan",
    "format_plans",
    "grasp_to_tcp",
    "make_safe",
    "motion_problem",
    "move_to",
    "pick_object",
    "plan_object",
    "plan_pick",
    "pose_problem",
    "prepare_robot",
    "robot_state_problem",
    "run_cell",
    "scene_changed",
    "tool_orientation",
]
