r"""One control period of the closed loop (thesis Fig 3.1), written in JAX.

Every control period Δ the loop reads the simulated state, decides the path
acceleration the object should have over the coming period, and solves the
mechanism LP of that instant (the planner's own exact step,
:func:`ihm_jax.planner.solve_step`) for the torques it holds over the period.

1. Measured path coordinate s and rate ṡ (COM x for sliding and rolling, tilt θ for
   tipping).
2. The commanded acceleration, by ``ClosedLoopOptions.law``:

   - ``"track"`` (default): computed-torque tracking of the nominal path. With the
     model's path :math:`s_r` (``PlanModel.path``: its SVAJ sampled, the last waypoint
     at rest once the motion is over),

     .. math:: a_{cmd} = \ddot s_r(t + \Delta/2) + 2\zeta\omega(\dot s_r(t) - \dot s)
               + \omega^2 (s_r(t) - s) - \hat d,

     the reference acceleration at the period's middle (the torques are held over the
     period) and a critically damped second-order error for ζ = 1 (``bandwidth`` ω,
     ``damping`` ζ).
   - ``"replan"``: the thesis's re-planning. A new quintic SVAJ segment
     (:func:`ihm_jax.trajectory.svaj_coefficients`, non-rest boundary conditions)
     from :math:`(s, \dot s, a_0)` to the segment's goal waypoint at rest over
     :math:`T = \max(t_{j+1} - t, T_{min})`, with :math:`a_0` the previous period's
     reference acceleration; :math:`a_{cmd}` is its mean acceleration over the period
     minus :math:`\hat d`. The floor :math:`T_{min}` keeps the polynomial from demanding
     unbounded accelerations as :math:`T \to 0` (the overshoot the thesis met, §3.2).

   In both, :math:`\hat d` estimates the acceleration the model misses (soft contact,
   rolling fingertip, friction creep), a first-order disturbance observer:
   :math:`\hat d_{k} = \hat d_{k-1} + k_d\,(a_{meas} - a_{cmd,k-1} - \hat d_{k-1})`,
   with :math:`a_{meas}` the measured mean acceleration of the last period.
3. The object motion (pose from the primitive's law at the measured s, velocity at the
   period's mean rate :math:`\dot s + a_{cmd}\Delta/2` so the kinetic-friction direction
   is the one the object will move in, acceleration :math:`a_{cmd}`) → contact point →
   IK → the step LP, with the primitive's own options: the objective, the friction
   safety factors and normal-force floor of its scene, the transmission range
   :math:`[c_{min}, c_{max}]` (the applied T1/T2 stays inside it), the torque limits.
   If that step is not OK (infeasible, unreachable, singular, unbounded), the previous
   torques are held and the status says so.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from .. import params
from ..dynamics import mechanism as mech
from ..dynamics.primitives import law as primitive_law
from ..planner import PlanModel, PlanOptions, StepStatus
from ..planner import solve_step as planner_solve_step
from ..trajectory import GRID_EPS, sample_svaj, svaj_coefficients, whole_steps

__all__ = [
    "LAWS",
    "ClosedLoopOptions",
    "ControlState",
    "LoopCounts",
    "at_goal",
    "control_step",
    "loop_counts",
    "loop_periods",
    "path_coordinate",
    "physics_substeps",
    "solve_step",
]


LAWS = ("track", "replan")


@dataclasses.dataclass(frozen=True)
class ClosedLoopOptions:
    """Settings of the closed loop (static).

    Attributes:
      period: control period Δ [s] (the plan's dt by default in the callers).
      law: "track" (computed-torque tracking of the nominal path, the default) or
        "replan" (the thesis's re-planned quintic to the segment's goal).
      bandwidth, damping: ω [rad/s] and ζ of the tracking law's error dynamics.
      min_horizon: T_min, the shortest re-plan horizon [s] ("replan").
      settle_time: time allowed after the primitive's end to reach the goal [s].
      observer_gain: k_d of the disturbance observer (0 turns it off), per period.
      goal_tolerance: position tolerance at the goal [m] (tilt: [rad]).
      velocity: the measured rate the loop uses: "instant" (the simulator's velocity at
        the period's start) or "mean" (the pose difference over the last period).
      midpoint: evaluate the step's dynamics at the period's mean rate ṡ + a Δ/2
        (True) or at the measured rate (False).
      friction_safety: (finger, ground) factors ≥ 1 on top of the primitive's own: each
        period's step is planned with cones μ/(s_scene s_loop) where that step is
        feasible, else with the primitive's cones (a margin from the edges where one
        exists, never a failure for want of it). Default 1.3 each: at (1, 1) 3 of 48
        random tipping variants (seed 12) lose the contact or diverge near the top,
        where the finger force is small (docs/validation.md).
      rest_velocity, rest_acceleration: optional dead band of the sliding direction
        [m/s], [m/s²] (0, 0: off, the planner's own rule): below both the object is
        taken at rest (no kinetic friction planned); below the first only, it moves
        the way it accelerates. Off by default: over random sliding variants it did
        not raise the success rate (docs/validation.md).
    """

    period: float = 0.01
    law: str = "track"
    bandwidth: float = 20.0
    damping: float = 1.0
    min_horizon: float = 0.15
    settle_time: float = 0.5
    observer_gain: float = 0.3
    goal_tolerance: float = 1e-3
    velocity: str = "instant"
    midpoint: bool = True
    rest_velocity: float = 0.0
    rest_acceleration: float = 0.0
    friction_safety: tuple[float, float] = (1.3, 1.3)

    def __post_init__(self):
        if self.law not in LAWS:
            raise ValueError(f"ClosedLoopOptions.law must be one of {LAWS}, got {self.law!r}")
        for name in ("period", "min_horizon", "bandwidth", "damping"):
            v = getattr(self, name)
            if not (v > 0):
                raise ValueError(f"ClosedLoopOptions.{name} must be > 0, got {v!r}")
        if not (self.settle_time >= 0):
            raise ValueError(f"ClosedLoopOptions.settle_time must be ≥ 0, got {self.settle_time!r}")
        if not (self.rest_velocity >= 0 and self.rest_acceleration >= 0):
            raise ValueError("ClosedLoopOptions.rest_velocity and rest_acceleration must be ≥ 0")
        if self.velocity not in ("instant", "mean"):
            raise ValueError(
                f"ClosedLoopOptions.velocity must be 'instant' or 'mean', got {self.velocity!r}"
            )
        fs = self.friction_safety
        if not (len(fs) == 2 and all(isinstance(x, (int, float)) and x >= 1 for x in fs)):
            raise ValueError(
                f"ClosedLoopOptions.friction_safety must be two factors ≥ 1, got {fs!r}"
            )
        if not (0 <= self.observer_gain <= 1):
            raise ValueError(
                f"ClosedLoopOptions.observer_gain must lie in [0, 1], got {self.observer_gain!r}"
            )


class ControlState(NamedTuple):
    """What the loop carries between periods (scalars unless noted)."""

    a_ref: Array  # re-planned (reference) acceleration of the last period
    a_cmd: Array  # acceleration commanded last period (a_ref − d̂)
    v_prev: Array  # ṡ measured at the last period's start
    disturbance: Array  # d̂
    tau: Array  # (2,) torques applied last period
    F23: Array  # (2,) the contact force on the fingertip of the step applied (planar)


class LoopCounts(NamedTuple):
    """The closed loop's counts for each world, from its durations alone (int64, the
    durations' batch shape), shared by the C engine and MJX.

    Attributes:
      periods: control periods the world runs: its motion plus the settling time, whole
        periods (:func:`ihm_jax.trajectory.whole_steps`).
      goal_from: the goal test (:func:`at_goal`) applies at the end of period ``k`` once
        ``k + 1 ≥ goal_from``, the first period that ends at or after the motion's end.
      motion_rows: the rows ``i Δ`` (``i ≤ motion_rows``) within the motion, scored
        against the plan.
    """

    periods: np.ndarray
    goal_from: np.ndarray
    motion_rows: np.ndarray


def loop_counts(durations, cl: ClosedLoopOptions) -> LoopCounts:
    """:class:`LoopCounts` of ``durations`` (S,) or (B, S)."""
    motion = np.sum(np.asarray(durations, dtype=np.float64), axis=-1)
    rows = whole_steps(motion, cl.period)
    goal_from = np.where(rows * cl.period >= motion - GRID_EPS * cl.period, rows, rows + 1)
    return LoopCounts(whole_steps(motion + cl.settle_time, cl.period), goal_from, rows)


def loop_periods(durations, cl: ClosedLoopOptions) -> int:
    """Control periods of a closed-loop run, the longest world's
    (:attr:`LoopCounts.periods`): the length of the MJX batch's scan. ``durations``:
    (S,) or (B, S)."""
    return int(np.max(loop_counts(durations, cl).periods))


def physics_substeps(period: float, timestep: float) -> int:
    """Physics steps per control period; the period must be a whole number of them
    (within 1e-9 s), else ValueError naming both."""
    sub = round(float(period) / float(timestep))
    if sub < 1 or abs(sub * float(timestep) - float(period)) > 1e-9:
        raise ValueError(
            f"the control period {period} s must be a whole number of physics steps "
            f"(timestep {timestep} s)"
        )
    return sub


def initial_control_state(dtype=float) -> ControlState:
    z = jnp.zeros((), dtype)
    return ControlState(z, z, z, z, jnp.zeros(2, dtype), jnp.zeros(2, dtype))


def path_coordinate(kind: str, pose: Array, vel: Array) -> tuple[Array, Array]:
    """(s, ṡ) of the primitive from the object pose and velocity (3,) each (the law's
    :meth:`~ihm_jax.dynamics.primitives.Law.path_coordinate`)."""
    return primitive_law(kind).path_coordinate(pose, vel)


def at_goal(kind: str, cl: ClosedLoopOptions, goal, pose_before, pose_now):
    """The loop's stop test: the object at the last waypoint and at rest.

    |s − goal| ≤ tolerance now, and the net motion over the last period
    |s − s_before| ≤ tolerance / 0.1 s × period (the mean rate; the instantaneous one
    is contact chatter). NumPy or JAX inputs; the caller checks the time.
    """
    s, _ = path_coordinate(kind, pose_now, pose_now)
    s_before, _ = path_coordinate(kind, pose_before, pose_before)
    tol = cl.goal_tolerance
    return (abs(s - goal) <= tol) & (abs(s - s_before) <= tol / 0.1 * cl.period)


def solve_step(scene: mech.Scene, opts: PlanOptions, motion: mech.ObjectMotion, slide_sign=None):
    """Torques (2,), StepStatus and contact force F23 (2,) of one mechanism LP, as the
    planner solves it."""
    sol = planner_solve_step(scene, opts, motion, slide_sign)
    return sol.tau, sol.status, sol.x[4:6]


def control_step(
    model: PlanModel,
    cl: ClosedLoopOptions,
    t: Array,
    pose: Array,
    vel: Array,
    state: ControlState,
    first: Array,
) -> tuple[Array, Array, ControlState, Array]:
    """One period of the loop: torques to hold over [t, t + Δ) (module docstring).

    Args:
      model: the primitive's :class:`~ihm_jax.planner.PlanModel` (its path sampled,
        never rebuilt; its options static).
      cl: loop options (static).
      t: () time; pose, vel: (3,) measured object pose and velocity.
      state: :class:`ControlState` from the previous period.
      first: () bool, True in the first period (no measured acceleration yet).

    Returns:
      (tau (2,), status () StepStatus, new state, reference: the path coordinate
      tracked this period ("track") or the goal waypoint driven to ("replan")).
    """
    prim, opts = model.primitive, model.options
    scene, waypoints, durations = prim.scene, prim.waypoints, prim.durations
    dt = cl.period
    s, v = path_coordinate(opts.kind, pose, vel)
    ends = jnp.cumsum(durations)
    n_seg = durations.shape[0]
    j = jnp.clip(jnp.searchsorted(ends, t, side="right"), 0, n_seg - 1)
    # Disturbance observer on the acceleration the last command missed.
    a_meas = (v - state.v_prev) / dt
    innov = jnp.where(first, 0.0, a_meas - state.a_cmd - state.disturbance)
    dist = state.disturbance + cl.observer_gain * innov
    if cl.law == "track":
        # Feed-forward: the reference acceleration at the period's middle (the torques
        # are held over it); feedback: the errors now.
        times = jnp.clip(jnp.stack([t, t + 0.5 * dt]), 0.0, ends[-1])
        ref = model.path(times)
        w = cl.bandwidth
        a_ref = ref.a[1] + 2.0 * cl.damping * w * (ref.v[0] - v) + w * w * (ref.s[0] - s)
        goal = ref.s[0]
    else:
        goal = waypoints[j + 1]
        horizon = jnp.maximum(ends[j] - t, cl.min_horizon)
        a0 = jnp.where(first, 0.0, state.a_ref)
        coeffs = svaj_coefficients(
            jnp.stack([s, goal]),
            horizon[None],
            velocities=jnp.stack([v, jnp.zeros_like(v)]),
            accelerations=jnp.stack([a0, jnp.zeros_like(a0)]),
        )
        v_next = sample_svaj(coeffs, horizon[None], jnp.asarray(dt, coeffs.dtype)).v
        a_ref = (v_next - v) / dt
    a_cmd = a_ref - dist
    # The torques are held over the coming period: evaluate the dynamics at its mean
    # rate, so the kinetic-friction direction is the one the object will move in (at a
    # reversal the measured rate is ≈ 0 and its sign is chatter).
    v_mid = v + 0.5 * dt * a_cmd if cl.midpoint else v
    motion = opts.law.object_motion(scene, s, v_mid, a_cmd)
    # Sliding direction with a dead band: the measured rate near a reversal or at
    # rest is contact chatter, and a sign flipping with it flips the planned forces.
    slide = None
    if cl.rest_velocity > 0 or cl.rest_acceleration > 0:
        slide = jnp.where(
            jnp.abs(motion.vel[0]) >= cl.rest_velocity,
            jnp.sign(motion.vel[0]),
            jnp.where(jnp.abs(motion.acc[0]) >= cl.rest_acceleration, jnp.sign(motion.acc[0]), 0.0),
        )
    tau, status, f23 = solve_step(scene, opts, motion, slide)
    if cl.friction_safety != (1.0, 1.0):
        # The step with the loop's extra margin from the cones' edges where it is
        # feasible, else the primitive's own.
        extra = jnp.asarray(cl.friction_safety, scene.friction_safety.dtype)
        safer = params.replace(scene, {"friction_safety": lambda s: s * extra})
        tau_s, status_s, f23_s = solve_step(safer, opts, motion, slide)
        use = status_s == StepStatus.OK
        tau = jnp.where(use, tau_s, tau)
        status = jnp.where(use, status_s, status)
        f23 = jnp.where(use, f23_s, f23)
    ok = status == StepStatus.OK
    tau = jnp.where(ok, tau, state.tau)
    f23 = jnp.where(ok, f23, state.F23)
    # Where the step failed the previous torques are held, and with them the previous
    # command: the observer must compare the next measurement with that one.
    a_cmd = jnp.where(ok, a_cmd, state.a_cmd)
    new = ControlState(a_ref=a_ref, a_cmd=a_cmd, v_prev=v, disturbance=dist, tau=tau, F23=f23)
    return tau, status, new, goal


control_step_jit = jax.jit(control_step, static_argnames=("cl",))
