"""Finger and object models: 2R finger kinematics and dynamics, object geometry."""

from .finger import STANDARD_GRAVITY as STANDARD_GRAVITY
from .finger import Elbow as Elbow
from .finger import FingerParams as FingerParams
from .finger import FingerPoints as FingerPoints
from .finger import JointMotion as JointMotion
from .finger import LinkKinematics as LinkKinematics
from .finger import coriolis as coriolis
from .finger import coriolis_matrix as coriolis_matrix
from .finger import fingertip as fingertip
from .finger import forward_kinematics as forward_kinematics
from .finger import gravity_torque as gravity_torque
from .finger import inverse_dynamics as inverse_dynamics
from .finger import inverse_kinematics as inverse_kinematics
from .finger import joint_motion as joint_motion
from .finger import joint_rates as joint_rates
from .finger import link_kinematics as link_kinematics
from .finger import mass_matrix as mass_matrix
from .finger import tip_jacobian as tip_jacobian
from .finger import tip_jacobian_dot as tip_jacobian_dot
from .objects import Box as Box
from .objects import Disk as Disk
from .objects import ObjectFrame as ObjectFrame
from .objects import PointKinematics as PointKinematics
from .objects import body_point_kinematics as body_point_kinematics
from .objects import com_offset as com_offset
from .objects import rotation as rotation
from .objects import to_com_frame as to_com_frame

__all__ = [
    "STANDARD_GRAVITY",
    "Box",
    "Disk",
    "Elbow",
    "FingerParams",
    "FingerPoints",
    "JointMotion",
    "LinkKinematics",
    "ObjectFrame",
    "PointKinematics",
    "body_point_kinematics",
    "com_offset",
    "coriolis",
    "coriolis_matrix",
    "fingertip",
    "forward_kinematics",
    "gravity_torque",
    "inverse_dynamics",
    "inverse_kinematics",
    "joint_motion",
    "joint_rates",
    "link_kinematics",
    "mass_matrix",
    "rotation",
    "tip_jacobian",
    "tip_jacobian_dot",
    "to_com_frame",
]
