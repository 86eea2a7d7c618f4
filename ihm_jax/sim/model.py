r"""MJCF model of a motion primitive, built from the same scene the planner reads.

Frames. The planner's plane (world frame at joint 1, x along the ground, y up;
docs/model.md) is MuJoCo's x–z plane, :math:`(x, y)_{plan} \mapsto (x, 0, y)_{mj}`,
:math:`g_{mj} = (g_x, 0, g_y)`, and every hinge turns about :math:`-\hat y_{mj}`, so a
positive hinge angle is the planner's counter-clockwise rotation.
``qpos = [q1, q2, Δx, Δy, θ]``: q1 the absolute angle of link 1, q2 the elbow angle
relative to link 1 (the planner's q), and the object COM's displacement from
``scene.start`` and its rotation (slide, slide, hinge), so the object pose is
``start + (Δx, Δy), θ``.

Bodies and contacts (docs/validation.md, "Model and settings"). The links carry the
configured masses, COM distances and planar inertias (out-of-plane moments equal to
them, never excited); the object is a box (sliding, tipping) or a cylinder on its side
(rolling); the ground is a plane through the object's lowest point at t = 0. Only
explicit pairs collide: fingertip–object (μ_finger) and object–ground (μ_ground),
condim 3, elliptic cones (``SimOptions.cone``). The ground pair is the object's own
geom (``ground_contact="solid"``: 4 corners of a box, 3 contacts of a cylinder) or its
section in the finger's plane (``"planar"``: a box's bottom edges as spheres of
``edge_radius``, a cylinder as a sphere of its radius: 2 or 1 contacts, fewer rows for
MJX's solver, valid while the object tilts by less than 90°). The fingertip is a sphere
of radius ρ on link 2 whose surface point along the t = 0 contact normal is the link's
end (the planner's point tip); as it rolls, the contact point moves by at most
ρ |Δθ₂| from the link end.

Actuation. ``"two"``: a torque motor on each joint, ctrl = (T1, T2). ``"single"``: one
motor on a fixed tendon :math:`\ell = c\,q_1 + q_2`, whose generalised force is
:math:`u\,\partial\ell/\partial q = u (c, 1)`: T1 = c T2, T2 = u (the thesis's Eq 2.32
with a constant c).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import mujoco
import numpy as np

from ..dynamics.finger import Elbow, forward_kinematics, inverse_kinematics
from ..dynamics.mechanism import Scene
from ..dynamics.primitives import law

__all__ = ["SimModel", "SimOptions", "build_mjcf", "build_model", "contact_point"]


@dataclasses.dataclass(frozen=True)
class SimOptions:
    """Simulation settings (static, hashable).

    The defaults are the reference settings of docs/validation.md.

    Attributes:
      timestep: physics step [s]; 0.5 ms resolves the stiff contacts below
        (MuJoCo wants ``timeconst ≥ 2 timestep``).
      solref: contact (timeconst [s], dampratio): a critically damped 2 ms spring.
        MuJoCo's default 20 ms lets a 4 N push sink millimetres into the object, and
        softer springs let the sliding finger lose the object open loop; at 2 ms the
        box still rocks on its bottom edges (force chatter; docs/validation.md).
      solimp: contact impedance (d0, d_width, width [m], mid, power). d near 1 makes
        the contact nearly hard; the penetration at the thesis's forces is ~10 µm.
      impratio: frictional-to-normal impedance ratio of elliptic cones (MuJoCo's
        default 1). Larger values make friction stickier, but at 10 they drive the
        rotation of a light object between the finger and the ground (the rolling
        disk) unstable at timesteps from 0.5 to 0.1 ms (docs/validation.md, "Contact
        settings").
      solver: "Newton" (reference) or "CG".
      cone: friction cone, "elliptic" (reference: the thesis's circular cone, exactly)
        or "pyramidal" (4 facets per contact; cheaper per iteration in MJX).
      iterations, ls_iterations, tolerance: constraint-solver limits.
      integrator: "implicitfast" (reference: it damps the contact chatter that "Euler"
        shows between a heavy link and a light box; docs/validation.md) or "Euler".
      fingertip_radius: ρ of the spherical fingertip [m].
      ground_contact: "solid" (reference: the object's geom against the plane) or
        "planar" (its section in the finger's plane: fewer contacts, faster in MJX).
      edge_radius: radius of the edge spheres of a box with ``ground_contact="planar"``
        [m].
      depth: the object's extent along the out-of-plane axis [m].
      link_radius: drawn radius of the finger links (no collision) [m].
      actuation: "two" (T1, T2 motors) or "single" (one motor, constant c = T1/T2).
      coupling: c of the single-actuator finger (T1 = c T2).
    """

    timestep: float = 5e-4
    solref: tuple[float, float] = (0.002, 1.0)
    solimp: tuple[float, float, float, float, float] = (0.99, 0.999, 1e-4, 0.5, 2.0)
    impratio: float = 1.0
    solver: str = "Newton"
    cone: str = "elliptic"
    iterations: int = 50
    ls_iterations: int = 20
    tolerance: float = 1e-10
    integrator: str = "implicitfast"
    fingertip_radius: float = 1e-3
    ground_contact: str = "solid"
    edge_radius: float = 1e-4
    depth: float = 0.02
    link_radius: float = 0.004
    actuation: str = "two"
    coupling: float = 0.0

    def __post_init__(self):
        pos = {
            "timestep": self.timestep,
            "impratio": self.impratio,
            "fingertip_radius": self.fingertip_radius,
            "edge_radius": self.edge_radius,
            "depth": self.depth,
            "link_radius": self.link_radius,
        }
        for name, v in pos.items():
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"SimOptions.{name} must be a finite number > 0, got {v!r}")
        if self.solver not in ("Newton", "CG"):
            raise ValueError(f"SimOptions.solver must be 'Newton' or 'CG', got {self.solver!r}")
        if self.cone not in ("elliptic", "pyramidal"):
            raise ValueError(
                f"SimOptions.cone must be 'elliptic' or 'pyramidal', got {self.cone!r}"
            )
        if self.integrator not in ("Euler", "implicitfast"):
            raise ValueError(
                f"SimOptions.integrator must be 'Euler' or 'implicitfast', got {self.integrator!r}"
            )
        if self.ground_contact not in ("solid", "planar"):
            raise ValueError(
                "SimOptions.ground_contact must be 'solid' or 'planar', got "
                f"{self.ground_contact!r}"
            )
        if self.actuation not in ("two", "single"):
            raise ValueError(
                f"SimOptions.actuation must be 'two' or 'single', got {self.actuation!r}"
            )
        if not math.isfinite(self.coupling):
            raise ValueError(f"SimOptions.coupling must be finite, got {self.coupling!r}")
        if self.iterations < 1 or self.ls_iterations < 1:
            raise ValueError("SimOptions.iterations and ls_iterations must be ≥ 1")
        if self.solref[0] < 2 * self.timestep:
            raise ValueError(
                f"timestep {self.timestep} s is too large for the contact time constant "
                f"solref[0] = {self.solref[0]} s: MuJoCo's stability rule needs "
                f"solref[0] ≥ 2 × timestep; use a timestep ≤ {self.solref[0] / 2:g} s"
            )


class SimModel(NamedTuple):
    """A compiled model and what a rollout needs to read it.

    Attributes:
      model: ``mujoco.MjModel``.
      xml: the MJCF text it was compiled from.
      qpos0: (5,) initial generalised coordinates (finger by IK, object at start).
      start: (2,) object COM at t = 0 (planner frame) [m].
      contact_body: (2,) the finger contact point as a body vector from the COM [m].
      ground_y: planner-frame height of the ground [m].
      kind: primitive kind.
      options: the :class:`SimOptions` used.
    """

    model: mujoco.MjModel
    xml: str
    qpos0: np.ndarray
    start: np.ndarray
    contact_body: np.ndarray
    ground_y: float
    kind: str
    options: SimOptions


def _f(x) -> str:
    return " ".join(f"{float(v):.17g}" for v in np.ravel(np.asarray(x, dtype=float)))


def mjcf_preamble(opts: SimOptions, gravity) -> str:
    """The compiler, option and default elements of every model built here: the
    timestep, the MuJoCo ``gravity`` (3,) and the solver settings of ``opts``; geoms
    collide only through explicit pairs; joints are frictionless, undamped, unlimited."""
    return f"""  <compiler angle="radian" autolimits="true"/>
  <option timestep="{_f(opts.timestep)}" gravity="{_f(gravity)}"
          integrator="{opts.integrator}" cone="{opts.cone}" solver="{opts.solver}"
          iterations="{opts.iterations}" ls_iterations="{opts.ls_iterations}"
          tolerance="{_f(opts.tolerance)}" impratio="{_f(opts.impratio)}"/>
  <default>
    <geom contype="0" conaffinity="0" condim="3"/>
    <joint damping="0" armature="0" frictionloss="0" limited="false"/>
  </default>
"""


def contact_point(scene: Scene, pose) -> np.ndarray:
    """World contact point (2,) of the object at pose (x, y, θ): c + R(θ) r."""
    pose = np.asarray(pose, float)
    r = np.asarray(scene.contact, float)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return pose[:2] + np.array([c * r[0] - s * r[1], s * r[0] + c * r[1]])


def _check_scene(scene: Scene) -> dict[str, float]:
    names = {
        "finger.l1": scene.finger.l1,
        "finger.l2": scene.finger.l2,
        "finger.m1": scene.finger.m1,
        "finger.m2": scene.finger.m2,
        "mass": scene.mass,
        "size[0]": scene.size[0],
        "size[1]": scene.size[1],
    }
    out = {}
    for name, v in names.items():
        x = float(np.asarray(v))
        if not (math.isfinite(x) and x > 0):
            raise ValueError(f"scene.{name} must be a finite number > 0, got {x!r}")
        out[name] = x
    for name, v in {
        "finger.i1": scene.finger.i1,
        "finger.i2": scene.finger.i2,
        "inertia": scene.inertia,
        "mu_finger": scene.mu_finger,
        "mu_ground": scene.mu_ground,
    }.items():
        x = float(np.asarray(v))
        if not (math.isfinite(x) and x >= 0):
            raise ValueError(f"scene.{name} must be a finite number ≥ 0, got {x!r}")
        out[name] = x
    for name, v in {"start": scene.start, "contact": scene.contact, "normal": scene.normal}.items():
        a = np.asarray(v, float)
        if a.shape != (2,) or not np.all(np.isfinite(a)):
            raise ValueError(f"scene.{name} must be a finite (2,) vector, got {a.tolist()}")
    return out


def _ground_contact(kind: str, w: float, h: float, opts: SimOptions, attrs: str):
    """(object geoms to add, the object–ground pairs) for ``opts.ground_contact``."""
    if opts.ground_contact == "solid":
        return "", f'<pair name="object_ground" geom1="ground" geom2="object" {attrs}/>'
    if law(kind).shape == "box":
        r = opts.edge_radius
        if not r < 0.5 * min(w, h):
            raise ValueError(
                f"SimOptions.edge_radius = {r} must be < half the box's smaller side "
                f"({0.5 * min(w, h)})"
            )
        # Sphere surfaces touch the bottom face and the sides: the edges at (±w/2, −h/2).
        at = [[sx * (0.5 * w - r), 0.0, r - 0.5 * h] for sx in (-1.0, 1.0)]
        geoms = "".join(
            f'\n      <geom name="ground_edge{i}" type="sphere" size="{_f(r)}" '
            f'pos="{_f(pos)}" mass="0" rgba=".2 .6 .9 1"/>'
            for i, pos in enumerate(at)
        )
        pairs = "\n    ".join(
            f'<pair name="object_ground{i}" geom1="ground" geom2="ground_edge{i}" {attrs}/>'
            for i in range(2)
        )
        return geoms, pairs
    geoms = f'\n      <geom name="ground_section" type="sphere" size="{_f(0.5 * w)}" mass="0"/>'
    return geoms, f'<pair name="object_ground" geom1="ground" geom2="ground_section" {attrs}/>'


_ik = jax.jit(inverse_kinematics, static_argnames="elbow")  # one dispatch per model built


def build_mjcf(scene: Scene, kind: str, elbow: Elbow = "up", opts: SimOptions = SimOptions()):
    """MJCF text and the initial state of one primitive's scene.

    Args:
      scene: the planner's :class:`~ihm_jax.dynamics.mechanism.Scene` (one, unbatched).
      kind: "sliding", "rolling" or "tipping" (box, cylinder, box).
      elbow: the IK branch the planner uses ("up" or "down").
      opts: :class:`SimOptions`.

    Returns:
      ``(xml, qpos0 (5,), ground_y)``.

    Raises:
      ValueError: unknown kind, a non-physical parameter, or a contact point the
        finger cannot reach at t = 0.
    """
    law(kind)  # ValueError naming the kinds for an unknown one
    p = _check_scene(scene)
    f = scene.finger
    l1, l2 = p["finger.l1"], p["finger.l2"]
    lc1, lc2 = float(np.asarray(f.lc1)), float(np.asarray(f.lc2))
    w, h = p["size[0]"], p["size[1]"]
    start = np.asarray(scene.start, float)
    ground_y = float(start[1] - 0.5 * h)
    tip0 = contact_point(scene, [start[0], start[1], 0.0])
    q, reachable = _ik(f, np.asarray(tip0), elbow)
    q0 = np.asarray(q, float)
    if not bool(reachable):
        raise ValueError(
            f"the contact point {tip0.tolist()} at t = 0 is outside the finger's workspace "
            f"(|L1 − L2| ≤ r ≤ L1 + L2 with L = ({l1}, {l2})); move the object"
        )
    # Sphere centre: ρ beyond the link end along the t = 0 outward contact normal,
    # written in link 2's frame (rotated by −θ2, θ2 = q1 + q2).
    n = np.asarray(scene.normal, float)
    n = n / np.linalg.norm(n)
    th2 = q0[0] + q0[1]
    c2, s2 = math.cos(-th2), math.sin(-th2)
    rho = opts.fingertip_radius
    n_link = np.array([c2 * n[0] - s2 * n[1], s2 * n[0] + c2 * n[1]])
    centre = np.array([l2, 0.0]) + rho * n_link
    g = np.asarray(f.gravity, float)
    d = opts.depth
    lr = opts.link_radius
    mu_f, mu_g = p["mu_finger"], p["mu_ground"]

    def inertia3(i: float) -> str:
        i = max(i, 1e-12)  # MuJoCo needs positive principal moments
        return _f([i, i, i])

    if law(kind).shape == "box":
        obj_geom = f'<geom name="object" type="box" size="{_f([w / 2, d / 2, h / 2])}"'
    else:
        obj_geom = (
            f'<geom name="object" type="cylinder" size="{_f([w / 2, d / 2])}" '
            'quat="0.7071067811865476 0.7071067811865476 0 0"'
        )
    solref, solimp = _f(opts.solref), _f(opts.solimp)
    ground_pair = (
        f'condim="3" friction="{_f([mu_g, mu_g, 0.005, 1e-4, 1e-4])}" '
        f'solref="{solref}" solimp="{solimp}"'
    )
    ground_geoms, ground_pairs = _ground_contact(kind, w, h, opts, ground_pair)
    if opts.actuation == "two":
        actuators = (
            '<motor name="T1" joint="q1" gear="1"/>\n    <motor name="T2" joint="q2" gear="1"/>'
        )
        tendon = ""
    else:
        tendon = (
            '<tendon>\n    <fixed name="coupling">\n'
            f'      <joint joint="q1" coef="{_f(opts.coupling)}"/>\n'
            '      <joint joint="q2" coef="1"/>\n    </fixed>\n  </tendon>'
        )
        actuators = '<motor name="u" tendon="coupling" gear="1"/>'
    xml = f"""<mujoco model="ihm_{kind}">
{mjcf_preamble(opts, [g[0], 0.0, g[1]])}  <worldbody>
    <geom name="ground" type="plane" size="1 1 0.01" pos="0 0 {_f(ground_y)}" rgba=".8 .8 .8 1"/>
    <body name="link1" pos="0 0 0">
      <joint name="q1" type="hinge" axis="0 -1 0"/>
      <inertial pos="{_f([lc1, 0, 0])}" mass="{_f(p["finger.m1"])}"
                diaginertia="{inertia3(p["finger.i1"])}"/>
      <geom name="link1" type="capsule" fromto="{_f([0, 0, 0, l1, 0, 0])}" size="{_f(lr)}"
            mass="0" rgba=".2 .2 .2 1"/>
      <body name="link2" pos="{_f([l1, 0, 0])}">
        <joint name="q2" type="hinge" axis="0 -1 0"/>
        <inertial pos="{_f([lc2, 0, 0])}" mass="{_f(p["finger.m2"])}"
                  diaginertia="{inertia3(p["finger.i2"])}"/>
        <geom name="link2" type="capsule" fromto="{_f([0, 0, 0, l2, 0, 0])}"
              size="{_f(0.75 * lr)}" mass="0" rgba=".3 .3 .3 1"/>
        <geom name="fingertip" type="sphere" size="{_f(rho)}"
              pos="{_f([centre[0], 0.0, centre[1]])}" mass="0" rgba=".9 .1 .1 1"/>
        <site name="tip" pos="{_f([l2, 0, 0])}" size="0.0005"/>
      </body>
    </body>
    <body name="object" pos="{_f([start[0], 0.0, start[1]])}">
      <joint name="obj_x" type="slide" axis="1 0 0"/>
      <joint name="obj_y" type="slide" axis="0 0 1"/>
      <joint name="obj_theta" type="hinge" axis="0 -1 0"/>
      <inertial pos="0 0 0" mass="{_f(p["mass"])}" diaginertia="{inertia3(p["inertia"])}"/>
      {obj_geom} mass="0" rgba=".2 .6 .9 .6"/>{ground_geoms}
      <site name="contact" pos="{_f([scene.contact[0], 0.0, scene.contact[1]])}" size="0.0005"/>
    </body>
  </worldbody>
  <contact>
    <pair name="finger_object" geom1="fingertip" geom2="object" condim="3"
          friction="{_f([mu_f, mu_f, 0.005, 1e-4, 1e-4])}" solref="{solref}" solimp="{solimp}"/>
    {ground_pairs}
  </contact>
  {tendon}
  <actuator>
    {actuators}
  </actuator>
</mujoco>
"""
    qpos0 = np.array([q0[0], q0[1], 0.0, 0.0, 0.0])
    return xml, qpos0, ground_y


def build_model(
    scene: Scene, kind: str, elbow: Elbow = "up", opts: SimOptions = SimOptions()
) -> SimModel:
    """Compile :func:`build_mjcf` and check the t = 0 placement.

    Raises:
      ValueError: as :func:`build_mjcf`, or if the compiled fingertip is more than
        1e-6 m from the contact point at t = 0 (a builder bug, never expected).
    """
    xml, qpos0, ground_y = build_mjcf(scene, kind, elbow, opts)
    model = mujoco.MjModel.from_xml_string(xml)
    sm = SimModel(
        model=model,
        xml=xml,
        qpos0=qpos0,
        start=np.asarray(scene.start, float),
        contact_body=np.asarray(scene.contact, float),
        ground_y=ground_y,
        kind=kind,
        options=opts,
    )
    gap = float(
        np.linalg.norm(tip_position(sm, qpos0) - contact_point(scene, object_pose(sm, qpos0)))
    )
    if gap > 1e-6:
        raise ValueError(f"fingertip placed {gap:.3g} m from the contact point at t = 0")
    return sm


def object_pose(sm: SimModel, qpos) -> np.ndarray:
    """Planner-frame object pose (..., 3) from qpos (..., 5)."""
    qpos = np.asarray(qpos, float)
    return np.concatenate([sm.start + qpos[..., 2:4], qpos[..., 4:5]], axis=-1)


def tip_position(sm: SimModel, qpos) -> np.ndarray:
    """Planner-frame end of link 2 (2,) by MuJoCo's own forward kinematics."""
    data = mujoco.MjData(sm.model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(sm.model, data)
    p = data.site("tip").xpos
    return np.array([p[0], p[2]])


def finger_tip_fk(scene: Scene, q) -> np.ndarray:
    """The planner's forward kinematics of the link end (2,), for cross-checks."""
    return np.asarray(forward_kinematics(scene.finger, np.asarray(q)).tip)
