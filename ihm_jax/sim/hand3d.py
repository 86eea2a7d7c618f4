r"""MJCF model of the whole hand in 3-D: every finger a body, the object free.

Built from the same hand, grasp and plan the support planner reads
(:mod:`ihm_jax.hand`), at the placement of a plan's first step:

- **Fingers.** Each finger of the :class:`~ihm_jax.hand.model.Hand` is a chain of two
  bodies under a base body at its pose :math:`g_{WB}`. Both hinges turn about the base's
  x axis (the plane's normal :math:`n = R_B e_x`), and link i lies along the link frame's
  y axis. A point :math:`(u, v)` of the planar model is then :math:`(0, u, v)` in B
  (Eq 4.1), and a hinge angle is the planar model's angle: :math:`q_1` absolute,
  :math:`q_2` relative to link 1. The links carry the configured lengths, masses, COM
  distances and planar inertias (their other principal moments are the same: only the
  hinge axis can be excited). A torque motor drives each joint.
- **Fingertips.** A sphere of radius ρ on link 2 whose surface point along the first
  step's outward contact normal is the link's end, i.e. the planned contact point (less
  a 1 µm preload into the object, so that every contact is found at t = 0).
- **Object.** A box with a free joint (6 DoF): its depth along body x (the grasp's
  ``object_depth``), its width and height along y and z. It has the scene's mass, its
  planar inertia about body x and the box's own moments about y and z. It starts at the
  placed COM and orientation of step 0.
- **Contacts.** Only explicit pairs collide: each fingertip with the object, at that
  finger's friction (the manipulator's μ_finger, each support's μ), condim 3, elliptic
  cones by default. There is no palm or ground: the support fingers hold the object.

``qpos = [q1, q2 of every finger in the hand's order, object COM (3), quaternion (4)]``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import mujoco
import numpy as np

from ..hand.model import Grasp, Hand
from .model import SimOptions, _f, mjcf_preamble

__all__ = ["HandSimModel", "build_hand_model", "hand_tip_positions", "object_inertia"]


class HandSimModel(NamedTuple):
    """A compiled 3-D hand model and what places it (NumPy; F fingers, M supports)."""

    model: mujoco.MjModel
    xml: str
    qpos0: np.ndarray  # (2F + 7,) the state at step 0
    names: tuple[str, ...]  # finger names, hand order
    manipulator: int  # hand index of the manipulating finger
    supports: tuple[int, ...]  # hand index of each support finger (grasp order)
    contacts0: np.ndarray  # (F, 3) each finger's planned contact point at step 0, world
    options: SimOptions


# Each fingertip sphere starts this far [m] inside the object, so that every contact is
# found at t = 0 (exactly touching, round-off decides; a contact margin would inflate
# the geometry instead: MuJoCo's explicit pairs do not subtract a gap from it).
_PRELOAD = 1e-6


def object_inertia(scene, grasp: Grasp) -> np.ndarray:
    """Principal moments (3,) of the simulated box about body x, y, z: the scene's
    planar inertia about x, and the box's own about y and z (its depth d along x, width
    w along y, height h along z): m (d² + h²)/12, m (d² + w²)/12."""
    d = float(np.asarray(grasp.depth))
    w, h = (float(v) for v in np.asarray(scene.size))
    m = float(np.asarray(scene.mass))
    return np.array(
        [float(np.asarray(scene.inertia)), m * (d**2 + h**2) / 12, m * (d**2 + w**2) / 12]
    )


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _quat(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).ravel())
    return q


def build_hand_model(
    support_plan,
    scene,
    hand: Hand,
    grasp: Grasp,
    opts: SimOptions | None = None,
    without: tuple[str, ...] = (),
) -> HandSimModel:
    """Compile the hand, the fingers' and the object's state at the plan's first step.

    Args:
      support_plan: the primitive's :class:`~ihm_jax.hand.plan3d.SupportPlan` (one
        plan, unbatched): the placed object pose, the support fingers' joint angles and
        contact points, and the manipulating finger's joint angles at step 0.
      scene: the planar primitive's :class:`~ihm_jax.dynamics.mechanism.Scene`.
      hand, grasp: the :class:`~ihm_jax.hand.model.Hand` and its
        :class:`~ihm_jax.hand.model.Grasp`.
      opts: :class:`~ihm_jax.sim.model.SimOptions` (timestep, contact settings,
        fingertip radius, solver; ``depth`` is the grasp's here).
      without: fingers whose fingertip–object pair is left out: the finger is built and
        driven, but cannot touch the object (a planted failure for tests).

    Raises:
      ValueError: a support contact outside its finger's workspace or plane at step 0
        (the plan says so), or a compiled fingertip more than 1e-6 m from its contact
        point (a builder bug, never expected).
    """
    sp = support_plan
    so = SimOptions() if opts is None else opts
    unknown = sorted(set(without) - set(hand.names))
    if unknown:
        raise ValueError(f"without: no finger named {unknown} in the hand {list(hand.names)}")
    if not bool(np.all(np.asarray(sp.reachable)[0])):
        bad = [
            hand.names[i] for i, ok in zip(grasp.supports, np.asarray(sp.reachable)[0]) if not ok
        ]
        raise ValueError(f"support finger(s) {bad} cannot reach their contact at t = 0")
    n_f = hand.n_fingers
    placed = sp.placed
    com0 = np.asarray(placed.com[0], float)
    R0 = np.asarray(placed.R[0], float)
    q0 = np.zeros((n_f, 2))
    q0[grasp.manipulator] = np.asarray(sp.manip_q[0], float)
    contacts = np.zeros((n_f, 3))
    contacts[grasp.manipulator] = np.asarray(placed.manip_contact[0], float)
    # Outward contact normals in W at step 0: the manipulator's from the scene (planar
    # body normal (n_x, n_y) → body (0, n_x, n_y)), the supports' the grasp's inward
    # normals reversed.
    outward = np.zeros((n_f, 3))
    n2 = np.asarray(scene.normal, float)
    outward[grasp.manipulator] = R0 @ np.array([0.0, n2[0], n2[1]])
    for j, i in enumerate(grasp.supports):
        q0[i] = np.asarray(sp.q[0, j], float)
        contacts[i] = np.asarray(placed.support_points[0, j], float)
        outward[i] = -(R0 @ np.asarray(grasp.normals[j], float))
    mu = np.zeros(n_f)
    mu[grasp.manipulator] = float(np.asarray(scene.mu_finger))
    for j, i in enumerate(grasp.supports):
        mu[i] = float(np.asarray(grasp.mu[j]))
    rho, lr = so.fingertip_radius, so.link_radius
    bases = np.asarray(hand.bases, float)
    fingers = hand.fingers
    solref, solimp = _f(so.solref), _f(so.solimp)
    bodies, pairs, actuators = [], [], []
    # The grasp's fingers, in hand order (a finger with no role is left out).
    kept = [i for i in range(n_f) if i == grasp.manipulator or i in grasp.supports]
    for i in kept:
        name = hand.names[i]
        l1, l2 = float(fingers.l1[i]), float(fingers.l2[i])
        lc1, lc2 = float(fingers.lc1[i]), float(fingers.lc2[i])
        m1, m2 = float(fingers.m1[i]), float(fingers.m2[i])
        i1, i2 = max(float(fingers.i1[i]), 1e-12), max(float(fingers.i2[i]), 1e-12)
        RB, pB = bases[i, :3, :3], bases[i, :3, 3]
        th2 = float(q0[i, 0] + q0[i, 1])
        # Sphere centre in link 2's frame: the link end plus ρ along the outward normal
        # (less the preload).
        centre = np.array([0.0, l2, 0.0]) + (rho - _PRELOAD) * (_rot_x(th2).T @ RB.T @ outward[i])
        bodies.append(
            f"""    <body name="{name}_base" pos="{_f(pB)}" quat="{_f(_quat(RB))}">
      <body name="{name}_link1">
        <joint name="{name}_q1" type="hinge" axis="1 0 0"/>
        <inertial pos="{_f([0, lc1, 0])}" mass="{_f(m1)}" diaginertia="{_f([i1, i1, i1])}"/>
        <geom name="{name}_link1" type="capsule" fromto="{_f([0, 0, 0, 0, l1, 0])}"
              size="{_f(lr)}" mass="0" rgba=".2 .2 .2 1"/>
        <body name="{name}_link2" pos="{_f([0, l1, 0])}">
          <joint name="{name}_q2" type="hinge" axis="1 0 0"/>
          <inertial pos="{_f([0, lc2, 0])}" mass="{_f(m2)}" diaginertia="{_f([i2, i2, i2])}"/>
          <geom name="{name}_link2" type="capsule" fromto="{_f([0, 0, 0, 0, l2, 0])}"
                size="{_f(0.75 * lr)}" mass="0" rgba=".3 .3 .3 1"/>
          <geom name="{name}_tip" type="sphere" size="{_f(rho)}" pos="{_f(centre)}"
                mass="0" rgba=".9 .1 .1 1"/>
          <site name="{name}_tip" pos="{_f([0, l2, 0])}" size="0.0005"/>
        </body>
      </body>
    </body>"""
        )
        pairs += (
            []
            if name in without
            else [
                f'    <pair name="{name}_object" geom1="{name}_tip" geom2="object" condim="3" '
                f'friction="{_f([mu[i], mu[i], 0.005, 1e-4, 1e-4])}" solref="{solref}" '
                f'solimp="{solimp}"/>'
            ]
        )
        actuators.append(
            f'    <motor name="{name}_T1" joint="{name}_q1" gear="1"/>\n'
            f'    <motor name="{name}_T2" joint="{name}_q2" gear="1"/>'
        )
    d = float(np.asarray(grasp.depth))
    w, h = (float(v) for v in np.asarray(scene.size))
    m = float(np.asarray(scene.mass))
    inertia = object_inertia(scene, grasp)
    g = np.asarray(hand.gravity, float)
    nl = "\n"
    xml = f"""<mujoco model="ihm_hand">
{mjcf_preamble(so, g)}  <worldbody>
{nl.join(bodies)}
    <body name="object" pos="{_f(com0)}" quat="{_f(_quat(R0))}">
      <freejoint name="object"/>
      <inertial pos="0 0 0" mass="{_f(m)}" diaginertia="{_f(inertia)}"/>
      <geom name="object" type="box" size="{_f([d / 2, w / 2, h / 2])}" mass="0"
            friction="0 0 0" rgba=".2 .6 .9 .6"/>
    </body>
  </worldbody>
  <contact>
{nl.join(pairs)}
  </contact>
  <actuator>
{nl.join(actuators)}
  </actuator>
</mujoco>
"""
    model = mujoco.MjModel.from_xml_string(xml)
    qpos0 = np.concatenate([q0[kept].ravel(), com0, _quat(R0)])
    hm = HandSimModel(
        model=model,
        xml=xml,
        qpos0=qpos0,
        names=tuple(hand.names[i] for i in kept),
        manipulator=kept.index(grasp.manipulator),
        supports=tuple(kept.index(i) for i in grasp.supports),
        contacts0=contacts[kept],
        options=so,
    )
    gap = np.linalg.norm(hand_tip_positions(hm, qpos0) - hm.contacts0, axis=1)
    if gap.max() > 1e-6:
        raise ValueError(f"fingertips placed up to {gap.max():.3g} m from their contacts at t = 0")
    return hm


def hand_tip_positions(hm: HandSimModel, qpos) -> np.ndarray:
    """World position (F, 3) of every finger's link end, by MuJoCo's forward kinematics."""
    data = mujoco.MjData(hm.model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(hm.model, data)
    return np.stack([data.site(f"{n}_tip").xpos.copy() for n in hm.names])
