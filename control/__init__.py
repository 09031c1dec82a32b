"""vico.control: KUKA LWR IV model, visual coordination task, TA / PG / QP laws, closed-loop simulation."""

from .config import ControlConfig, Gains, control_config, gains_from
from .laws import LAWS, Controller, ProjectedGradient, QPLaw, TaskAugmentation, dls_pinv, make_law
from .limits import Reference, TaskLimiter, TaskLimitSphere, TaskState
from .robot import JointLimits, Kinematics, KukaLWR4
from .simulate import (
    CAMERA_PATHS,
    PoseStream,
    StreamingSimulation,
    TrackingResult,
    camera_path,
    initial_configuration,
    pose_stream,
    simulate,
)
from .tasks import PositionTask, RelaxedPointingTask, desired_task, desired_task_rate

__all__ = [
    "CAMERA_PATHS",
    "LAWS",
    "ControlConfig",
    "Controller",
    "Gains",
    "JointLimits",
    "Kinematics",
    "KukaLWR4",
    "PoseStream",
    "PositionTask",
    "ProjectedGradient",
    "QPLaw",
    "Reference",
    "RelaxedPointingTask",
    "StreamingSimulation",
    "TaskAugmentation",
    "TaskLimitSphere",
    "TaskLimiter",
    "TaskState",
    "TrackingResult",
    "camera_path",
    "control_config",
    "desired_task",
    "desired_task_rate",
    "dls_pinv",
    "gains_from",
    "initial_configuration",
    "make_law",
    "pose_stream",
    "simulate",
]
