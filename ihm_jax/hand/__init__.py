"""Multi-fingered manipulation in 3D (thesis Chapter 4): rigid-body tools, a hand of
planar 2R fingers, the primitive placed on it, and support-finger forces and torques."""

from .model import PLANE as PLANE
from .model import Grasp as Grasp
from .model import Hand as Hand
from .model import contact_frame as contact_frame
from .model import finger_jacobian as finger_jacobian
from .model import finger_params as finger_params
from .model import finger_tip as finger_tip
from .model import plane_normal as plane_normal
from .model import point_to_plane as point_to_plane
from .model import point_to_world as point_to_world
from .model import vector_to_world as vector_to_world
from .placement import PlacedPrimitive as PlacedPrimitive
from .placement import place_primitive as place_primitive
from .plan3d import SupportOptions as SupportOptions
from .plan3d import SupportPlan as SupportPlan
from .plan3d import support_plan as support_plan
from .plan3d import support_plan_batch as support_plan_batch
from .plan3d import support_plans as support_plans
from .rigid import contact_matrix as contact_matrix
from .rigid import inverse_transform as inverse_transform
from .rigid import rot_x as rot_x
from .rigid import rot_y as rot_y
from .rigid import rot_z as rot_z
from .rigid import rotation_rpy as rotation_rpy
from .rigid import skew as skew
from .rigid import transform as transform
from .rigid import transform_point as transform_point
from .rigid import wrench_adjoint as wrench_adjoint
from .support import SupportForces as SupportForces
from .support import SupportProblem as SupportProblem
from .support import SupportStatus as SupportStatus
from .support import solve_support as solve_support
from .support import support_socp as support_socp
