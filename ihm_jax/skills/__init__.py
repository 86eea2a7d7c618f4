"""In-hand manipulation skills composed from 1-DoF primitives: tasks, the batched
composer, closed-loop execution in MuJoCo and a hand's skill score."""

from .composer import ComposedPrimitive as ComposedPrimitive
from .composer import Composition as Composition
from .composer import Role as Role
from .composer import Switch as Switch
from .composer import compose as compose
from .composer import compose_skill as compose_skill
from .config import SkillConfig as SkillConfig
from .config import load_skill_config as load_skill_config
from .config import skill_preset as skill_preset
from .task import SKILLS as SKILLS
from .task import Task as Task
from .task import skill_task as skill_task
from .task import translation_task as translation_task
