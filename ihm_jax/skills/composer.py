r"""Task → a feasible sequence of 1-DoF primitives with finger roles, by batched search.

:func:`compose` turns a :class:`~ihm_jax.skills.task.Task` into primitives, each with a
manipulating finger, supporting fingers, a contact point, a duration and the switches
between them (docs/skills.md, "The composer", has the whole method):

1. **Roles**: the fingers whose plane holds a leg's motion can manipulate it; the others
   support the box on its bottom face.
2. **Candidates** (:func:`candidates`, a :class:`CandidateTable`): every segment
   :math:`(u_i, u_j)` of a leg's split points, every contact offset and mean speed, as
   one batched :class:`~ihm_jax.planner.Primitive` (a translation is a sliding
   primitive).
3. **Evaluation**: all candidates in one :func:`~ihm_jax.planner.plan_batch` call; the
   support fingers' SOCPs solved lazily, only for candidates on a best path; links
   clear of the box and the support plane.
4. **Composition**: rest-to-rest primitives decouple, so a leg's best composition is a
   shortest path over the split points, each segment costing
   :math:`J = w_t T + w_\tau \max_k \|\tau_k\|_\infty + w_f \max_k F^{max}_k`, plus
   :math:`w_t T_{regrasp}` per switch; found on lower bounds first, its SOCPs then
   verified, until the best path is verified throughout (exact over the grid).

An impossible task returns ``feasible = False`` and a reason naming the furthest point
reached and the failure that stops it. Each chosen primitive carries its
:class:`~ihm_jax.planner.PlanModel` (the candidate's own leaves), which the execution
re-plans and simulates without a config in between.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..config import Config, parse_config
from ..dynamics.clearance import link_clearance
from ..dynamics.finger import inverse_kinematics
from ..hand.config import HandConfig
from ..hand.model import Grasp, Hand, contact_frame, finger_params, plane_normal, point_to_plane
from ..hand.plan3d import SupportOptions, support_plans
from ..hand.support import SupportProblem, SupportStatus, solve_support, support_status
from ..planner import PlanModel, PlanOptions, Primitive, StepStatus, make_model, plan_batch
from ..trajectory import GRID_EPS, padded_steps
from .config import SearchSection, SkillConfig
from .task import Task, pose

__all__ = [
    "Candidates",
    "ComposedPrimitive",
    "Composition",
    "Role",
    "Switch",
    "candidates",
    "compose",
    "compose_skill",
    "task_legs",
    "with_path",
]

_STATUS_MEANING = {
    "UNREACHABLE": "the contact point leaves the finger's workspace",
    "SINGULAR": "the finger is straight or folded",
    "INFEASIBLE": "no torques within the friction cones, transmission range and limits",
    "TOO_LONG": "slower than search.max_duration allows at that speed",
    "COLLISION": "a finger link passes through the object or below the support plane",
    "SOLVER_FAILED": "the solver did not converge",
    "UNBOUNDED": "the objective has no finite optimum (margin with no limit that binds)",
    "INVALID_INPUT": "NaN or inf in the step's data",
    "SUPPORT_UNREACHABLE": "a support contact leaves its finger's workspace",
    "SUPPORT_INFEASIBLE": "the support fingers cannot balance the object's wrench",
    "SUPPORT_SOLVER_FAILED": "the support SOCP did not converge",
}


@dataclasses.dataclass(frozen=True)
class Role:
    """Who does what: the manipulating finger and the support fingers' contacts."""

    manipulator: str
    supports: tuple[str, ...]
    support_contacts: np.ndarray  # (M, 3) object body frame
    spread: float  # × w/2
    base: np.ndarray  # (4, 4) the manipulating finger's base pose (its plane's frame)


@dataclasses.dataclass(frozen=True)
class ComposedPrimitive:
    """One primitive of a composed task (arrays: its valid steps only)."""

    kind: str
    leg: int
    t_start: float  # task time at which it starts [s]
    duration: float
    start: np.ndarray  # (4, 4) object pose in the hand frame
    goal: np.ndarray  # (4, 4)
    contact: np.ndarray  # (2,) planar contact point in the object's COM frame
    speed: float  # mean speed [m/s] of the candidate
    config: Config  # the planar primitive as a config (written with the composition)
    model: PlanModel  # the planar primitive planned (its own grid): re-planned, simulated
    plan: dict  # Plan fields, numpy, valid steps
    support: dict  # SupportPlan fields, numpy, valid steps
    peak_torque: float  # max |T_i| [N m]
    c_range: tuple[float, float]  # min, max of c over the steps where it is defined
    max_support_force: float  # max F^max [N]
    cost: float


@dataclasses.dataclass(frozen=True)
class Switch:
    """A rest phase between two primitives (contact re-establishment)."""

    t: float  # task time at which it starts [s]
    duration: float
    pose: np.ndarray  # (4, 4) object pose, at rest
    what: str
    hold_status: str  # SupportStatus of the supports holding the object alone
    hold_max_force: float  # their largest contact force [N]


@dataclasses.dataclass(frozen=True)
class Composition:
    """A composed task: feasible, or not with the reason."""

    task: Task
    feasible: bool
    reason: str
    role: Role | None
    primitives: list[ComposedPrimitive]
    switches: list[Switch]
    total_time: float
    cost: float
    stats: dict  # candidates evaluated, feasible counts, seconds, rejected roles


class _Leg(NamedTuple):
    u: np.ndarray  # (N + 1,) split points along the planar x axis
    v: float  # planar COM height
    poses: tuple[np.ndarray, np.ndarray]


def _plane_frame(hand: Hand, i: int) -> np.ndarray:
    return np.asarray(hand.bases[i], float)


def _to_plane(base: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(out-of-plane offset, u, v) of a hand point in finger i's base frame."""
    return base[:3, :3].T @ (np.asarray(p) - base[:3, 3])


def _manipulator_legs(task: Task, hand: Hand, i: int, h: float, grid: int, tol=1e-6):
    """The legs of ``task`` in finger i's plane, or the reason it cannot manipulate."""
    base = _plane_frame(hand, i)
    R_B = base[:3, :3]
    g = np.asarray(hand.gravity, float)
    n = R_B[:, 0]
    if abs(n @ g) > 1e-9 * max(1.0, float(np.linalg.norm(g))):
        return None, "its plane does not contain the hand's gravity"
    legs = []
    for k in range(task.n_legs):
        g0, g1 = task.poses[k], task.poses[k + 1]
        for gk in (g0, g1):
            if np.abs(gk[:3, :3] - R_B).max() > 1e-6:
                return None, "the object's body axes are not its plane's (body x ≠ its normal)"
        a, b = _to_plane(base, g0[:3, 3]), _to_plane(base, g1[:3, 3])
        if abs(a[0]) > tol or abs(b[0]) > tol:
            return None, f"the object's COM is {max(abs(a[0]), abs(b[0])):.3g} m off its plane"
        if abs(a[2] - h / 2) > tol or abs(b[2] - h / 2) > tol:
            return None, (
                f"the object does not rest on its ground line (COM height {a[2]:.4g} m "
                f"in its plane, want h/2 = {h / 2:.4g} m)"
            )
        if abs(b[1] - a[1]) < 1e-9:
            return None, f"leg {k} does not move the object"
        legs.append(_Leg(np.linspace(a[1], b[1], grid + 1), float(a[2]), (g0, g1)))
    return legs, ""


def _support_contacts(hand: Hand, m: int, supports, legs, w, h, depth, spread):
    """Body-frame bottom-face contacts (M, 3) of the supports, or the reason there are none.

    Support j sits at body y = spread · w/2 · s_j, s_j spaced in [−1, 1] in the order of
    the fingers' bases along the motion; body x is where its plane crosses the face.
    """
    g0 = legs[0].poses[0]
    R, c = g0[:3, :3], g0[:3, 3]
    axis = R[:, 1]  # body y: the motion direction for the manipulator's plane
    order = np.argsort([axis @ np.asarray(hand.bases[i][:3, 3]) for i in supports])
    s = np.linspace(-1.0, 1.0, len(supports)) if len(supports) > 1 else np.zeros(1)
    contacts = np.zeros((len(supports), 3))
    for rank, j in enumerate(order):
        i = supports[j]
        base = _plane_frame(hand, i)
        n = base[:3, 0]
        y, z = spread * w / 2 * s[rank], -h / 2
        a = n @ (R[:, 0])
        rhs = -n @ (c + R @ np.array([0.0, y, z]) - base[:3, 3])
        if abs(a) < 1e-9:
            if abs(rhs) > 1e-9:
                return None, f"{hand.names[i]}'s plane misses the bottom face"
            x = 0.0
        else:
            x = rhs / a
        if abs(x) > depth / 2 + 1e-12:
            return None, f"{hand.names[i]}'s plane crosses the bottom line outside the face"
        for leg in legs:  # the contact must stay in the plane along every leg
            for gk in leg.poses:
                p = gk[:3, 3] + gk[:3, :3] @ np.array([x, y, z])
                if abs(n @ (p - base[:3, 3])) > 1e-6:
                    return None, f"the motion leaves {hand.names[i]}'s plane"
        contacts[j] = (x, y, z)
    return contacts, ""


def _planar_config(cfg: SkillConfig, hc: HandConfig, hand: Hand, m: int, u0: float, v0: float):
    """The planar primitive template of manipulator m (a validated Config)."""
    f = hc.hand.fingers[m]
    o, ct, s = cfg.object, cfg.contact, cfg.search
    w, h = o.size
    g2 = np.asarray(hand.bases[m][:3, :3]).T @ np.asarray(hand.gravity)
    g2 = g2[1:]
    data: dict[str, dict] = {
        "finger": {
            "link_lengths": list(f.link_lengths),
            "link_masses": list(f.link_masses),
            "elbow": f.elbow,
        },
        "object": {"shape": "box", "mass": o.mass, "size": [w, h], "position": [u0, v0]},
        "contact": {
            "position": [0.0, h / 2],
            "frame": "com",
            "mu_finger": ct.mu_finger,
            "mu_ground": ct.mu_ground,
        },
        "environment": {
            "gravity": float(np.linalg.norm(g2)),
            "gravity_direction": float(np.arctan2(g2[1], g2[0]) % (2 * np.pi)),
        },
        "primitive": {
            "kind": "sliding",
            "waypoints": [u0, u0 + 0.01],
            "durations": [s.max_duration],
            "dt": s.dt,
        },
    }
    c_range, torque_limit = cfg.limits(hc)
    data["limits"] = {"c_range": list(c_range)}
    if torque_limit is not None:
        data["limits"]["torque_limit"] = list(torque_limit)
    if f.link_inertias is not None:
        data["finger"]["link_inertias"] = list(f.link_inertias)
    if o.inertia is not None:
        data["object"]["inertia"] = o.inertia
    return parse_config(data)


def _durations(du: np.ndarray, s: SearchSection) -> np.ndarray:
    """Durations (segments, speeds): |Δu| / v clipped to [T_min, T_max], then rounded up
    to whole control steps so that the last planned step is the goal, at rest. (A
    segment longer than T_max at speed v is not a candidate: see ``too_long``.)"""
    T = np.abs(du)[:, None] / np.asarray(s.speeds)[None, :]
    return _up_to_steps(np.clip(T, s.min_duration, s.max_duration), s.dt)


def _up_to_steps(T: np.ndarray, dt: float) -> np.ndarray:
    """``T`` rounded up to whole steps of ``dt`` (the grid rule's slack)."""
    return np.ceil(T / dt - GRID_EPS) * dt


def _first_failure(status: np.ndarray, valid: np.ndarray) -> int:
    bad = np.flatnonzero(valid & (status != StepStatus.OK))
    return int(bad[0]) if bad.size else -1


def compose(task: Task, cfg: SkillConfig, hc: HandConfig, progress=None) -> Composition:
    """Compose ``task`` on the hand of ``hc`` with the object and grid of ``cfg``.

    Args:
      task: the desired poses.
      cfg: the skill config (object, friction, transmission range, search grid).
      hc: the hand config (fingers and bases; support μ from its grasp).
      progress: optional callable taking one message string.

    Returns:
      :class:`Composition` (``feasible = False`` with a reason if no candidate works).
    """
    say = progress or (lambda msg: None)
    t_start = time.perf_counter()
    hand = hc.hand_arrays()
    s = cfg.search
    o = cfg.object
    w, h = o.size
    mu_by_finger = {sp.finger: sp.mu for sp in hc.grasp.supports}
    rejected: dict[str, str] = {}
    best: Composition | None = None
    n_cand = n_planar_ok = n_support = 0
    fail_notes: list[str] = []
    order = sorted(range(hand.n_fingers), key=lambda i: hand.names[i] != hc.grasp.manipulator)
    for m in order:
        legs, why = _manipulator_legs(task, hand, m, h, s.grid)
        if legs is None:
            rejected[hand.names[m]] = why
            continue
        supports = tuple(i for i in range(hand.n_fingers) if i != m)
        if len(supports) < 2:
            rejected[hand.names[m]] = "fewer than two fingers are left to support the object"
            continue
        roles, notes = [], []
        for spread in s.support_spreads:
            contacts, why = _support_contacts(hand, m, supports, legs, w, h, o.depth, spread)
            if contacts is None:
                notes.append(f"spread {spread}: {why}")
                continue
            roles.append((spread, contacts))
        if not roles:
            rejected[hand.names[m]] = "; ".join(notes) or "no support contacts"
            continue
        say(f"{hand.names[m]} manipulates; {len(roles)} support spread(s)")
        res = _search_manipulator(task, cfg, hc, hand, m, supports, legs, roles, mu_by_finger, say)
        n_cand += res["n_candidates"]
        n_planar_ok += res["n_planar_feasible"]
        n_support += res["n_support_checked"]
        comp = res["composition"]
        if comp.feasible and (best is None or comp.cost < best.cost):
            best = comp
        elif not comp.feasible:
            fail_notes.append(f"{hand.names[m]}: {comp.reason}")
    stats = {
        "candidates_planned": n_cand,
        "planar_feasible": n_planar_ok,
        "support_checked": n_support,
        "rejected_manipulators": rejected,
        "seconds": round(time.perf_counter() - t_start, 3),
    }
    if best is not None:
        return dataclasses.replace(best, stats=stats)
    reasons = fail_notes + [f"{k} cannot manipulate: {v}" for k, v in rejected.items()]
    return Composition(task, False, "; ".join(reasons), None, [], [], math.nan, math.inf, stats)


class CandidateTable(NamedTuple):
    """One row per candidate primitive (every field (n,))."""

    leg: np.ndarray  # int: the task leg
    segment: np.ndarray  # int: index into ``Candidates.pairs``
    start: np.ndarray  # int: i, the segment's first grid point on the leg
    end: np.ndarray  # int: j, its last
    speed: np.ndarray  # int: index into the search's speeds
    contact: np.ndarray  # int: index into the search's contact offsets
    u_start: np.ndarray  # the leg coordinate at i
    u_end: np.ndarray  # … at j
    duration: np.ndarray  # [s], whole control steps
    offset: np.ndarray  # the contact point's offset from the top face's centre [m]
    too_long: np.ndarray  # bool: slower than max_duration allows (planned, never chosen)

    @property
    def n(self) -> int:
        return int(self.leg.shape[0])


class Candidates(NamedTuple):
    """The candidate primitives of a manipulator over a task's legs."""

    table: CandidateTable
    pairs: list  # segment index → (i, j)
    template: Config  # the planar primitive the candidates vary
    prims: Primitive  # with a leading (n,) axis on every leaf
    opts: PlanOptions  # static, with n_steps fixed by the search grid


def candidates(cfg: SkillConfig, hc: HandConfig, hand: Hand, m: int, legs) -> Candidates:
    """Every (segment, speed, contact offset) of every leg as a batched Primitive."""
    s, o = cfg.search, cfg.object
    w = o.size[0]
    N = s.grid
    pairs = [(i, j) for i in range(N) for j in range(i + 1, N + 1)]
    offs = np.asarray(s.contact_offsets) * w / 2
    rows = []
    for k, leg in enumerate(legs):
        du = np.array([leg.u[j] - leg.u[i] for i, j in pairs])
        T = _durations(du, s)
        for p, (i, j) in enumerate(pairs):
            for a in range(len(s.speeds)):
                for b in range(offs.size):
                    long = abs(du[p]) / s.speeds[a] > s.max_duration * (1 + 1e-9)
                    rows.append((k, p, i, j, a, b, leg.u[i], leg.u[j], T[p, a], offs[b], long))
    cols = list(zip(*rows))
    tab = CandidateTable._make(
        [np.asarray(c, dtype=int) for c in cols[:6]]
        + [np.asarray(c, dtype=float) for c in cols[6:10]]
        + [np.asarray(cols[10], dtype=bool)]
    )
    n = tab.n
    template = _planar_config(cfg, hc, hand, m, float(legs[0].u[0]), legs[0].v)
    # One static shape per search grid (not per task): the longest allowed duration,
    # itself whole steps (see _durations), in buckets of 32 steps.
    longest = float(_up_to_steps(np.asarray(s.max_duration), s.dt))
    n_steps = padded_steps(longest, s.dt, multiple=32)
    opts = dataclasses.replace(template.options(), n_steps=n_steps)
    values = {
        "object.position[0]": tab.u_start,
        "object.position[1]": np.full(n, legs[0].v),
        "primitive.waypoints[0]": tab.u_start,
        "primitive.waypoints[1]": tab.u_end,
        "primitive.durations[0]": tab.duration,
        "contact.position[0]": tab.offset,
    }
    arrays = {k: jnp.asarray(v) for k, v in values.items()}
    prims = jax.jit(jax.vmap(template.primitive_arrays))(arrays)
    return Candidates(tab, pairs, template, prims, opts)


def _search_manipulator(task, cfg, hc, hand, m, supports, legs, roles, mu_by_finger, say):
    s, o = cfg.search, cfg.object
    N = s.grid
    cand = candidates(cfg, hc, hand, m, legs)
    tab, pairs, template, prims, opts = cand
    too_long = tab.too_long  # planned (one shape) but never chosen
    n, n_steps = tab.n, opts.n_steps
    offs = cfg.search.contact_offsets
    say(
        f"planning {n} candidate primitives ({len(pairs)} segments × {len(s.speeds)} speeds × "
        f"{len(offs)} contacts × {len(legs)} leg(s), {n_steps} steps each)"
    )
    plans = plan_batch(prims, opts)
    st = np.asarray(plans.status)
    valid = np.asarray(plans.valid)
    hits = link_clearance(
        np.asarray(plans.q),
        np.asarray(plans.object_pose),
        template.finger.link_lengths,
        o.size,
        template.object.position[1] - o.size[1] / 2,
    ).collides
    collides = np.any(hits & valid, axis=1)
    steps_ok = np.all((st == StepStatus.OK) | ~valid, axis=1) & ~collides
    planar_ok = steps_ok & ~too_long
    tau = np.where(valid[..., None], np.abs(np.asarray(plans.tau)), 0.0)
    peak = tau.max(axis=(1, 2))
    cost0 = s.w_time * tab.duration + s.w_torque * peak
    n_roles = len(roles)
    mu = np.array([mu_by_finger.get(hand.names[i], 0.9) for i in supports])
    if cfg.contact.mu_support is not None:
        mu = np.full(len(supports), cfg.contact.mu_support)
    grasps = Grasp(
        contacts=jnp.asarray(np.stack([c for _, c in roles])),
        normals=jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0]), (n_roles, len(supports), 3)),
        mu=jnp.broadcast_to(jnp.asarray(mu), (n_roles, len(supports))),
        depth=jnp.full((n_roles,), o.depth),
        manipulator=m,
        supports=supports,
    )
    # Lazy, exact support check: the shortest path on lower-bound costs (planar cost;
    # unverified candidates count as support-feasible with zero support force) is
    # verified by the SOCPs; failures are struck out, verified costs made exact, and
    # the search repeats until the best path consists of verified candidates only.
    # Candidates whose support contacts leave a support finger's workspace are struck
    # out first by kinematics alone (no SOCP needed).
    sopts = hc.options()  # the hand's [support] settings
    verify = _SupportVerifier(plans, prims.scene, hand, grasps, valid, say, sopts)
    holds = _static_holds(hand, grasps, o.mass, supports, legs[0].poses[0][:3, :3], sopts)
    # Best first over the roles: verify the path of the role whose lower bound is
    # lowest; stop when that path is verified throughout (then no role can beat it).
    # A role whose supports cannot hold the object alone composes one primitive only.
    reach = {
        r: _support_reach(hand, m, supports, legs, roles[r][1], tab) for r in range(len(roles))
    }
    for r in reach:
        verify.unreachable[r] = ~reach[r]
    limit = {r: s.max_primitives if holds[r][0] == SupportStatus.OK else 1 for r in reach}
    by_role: dict[int, tuple[float, int, list | None, str]] = {}
    costs: dict[int, np.ndarray] = {}
    todo_of: dict[int, list[int]] = {}
    stale = set(reach)  # roles whose verified candidates changed since their last path
    x_plan = np.asarray(plans.object_pose)[..., 0]  # for the reasons of failures
    while True:
        for r in stale:
            ok_r, force_r = verify.known(r, n)
            feasible = planar_ok & ok_r & reach[r]
            cost = costs[r] = cost0 + s.w_force * force_r
            comp_legs, why = [], ""
            if limit[r] == 1 and len(legs) > 1:
                why = (
                    "the supports cannot hold the object alone at the switch between legs "
                    f"({SupportStatus(holds[r][0]).name})"
                )
                by_role[r] = (math.inf, r, None, why)
                continue
            for k in range(len(legs)):
                path = _shortest_path(tab, k, pairs, feasible, cost, N, s, limit[r])
                if path is None:
                    why = f"leg {k}: " + _explain(
                        tab,
                        k,
                        pairs,
                        legs,
                        steps_ok,
                        st,
                        valid,
                        verify,
                        r,
                        s,
                        feasible,
                        hits,
                        x_plan,
                        limit[r],
                    )
                    if limit[r] == 1:
                        why += (
                            "; the supports cannot hold the object alone at a switch "
                            f"({SupportStatus(holds[r][0]).name}), so one primitive only"
                        )
                    break
                comp_legs.append(path)
            if why:
                by_role[r] = (math.inf, r, None, why)
                continue
            n_sw = sum(len(lp) for lp in comp_legs) - 1
            total = sum(cost[c] for lp in comp_legs for c in lp)
            by_role[r] = (total + s.w_time * s.regrasp_time * n_sw, r, comp_legs, "")
            todo = [c for lp in comp_legs for c in lp if not verify.checked(r, c)]
            # fill the batch with the next cheapest unverified candidates of those segments
            for c in list(todo):
                same = np.flatnonzero(
                    (tab.leg == tab.leg[c]) & (tab.segment == tab.segment[c]) & feasible
                )
                for c2 in same[np.argsort(cost[same], kind="stable")]:
                    if len(todo) >= verify.BATCH:
                        break
                    if c2 not in todo and not verify.checked(r, c2):
                        todo.append(int(c2))
            todo_of[r] = todo
        results = sorted(by_role.values(), key=lambda z: (z[0], z[1]))
        lead = results[0]
        if lead[2] is None or not todo_of[lead[1]]:
            break  # nothing feasible, or the cheapest lower bound is verified: optimal
        verify.check(lead[1], todo_of[lead[1]])
        stale = {lead[1]}
    total, r, best_legs, why = results[0]
    cost = costs[r]
    out: dict[str, Any] = {
        "n_candidates": n,
        "n_planar_feasible": int(planar_ok.sum()),
        "n_support_checked": verify.n_checked,
    }
    if best_legs is None:
        out["composition"] = Composition(task, False, why, None, [], [], math.nan, math.inf, {})
        return out
    spread, contacts = roles[r]
    role = Role(
        hand.names[m],
        tuple(hand.names[i] for i in supports),
        contacts,
        spread,
        np.asarray(hand.bases[m], float),
    )
    prim_list: list[ComposedPrimitive] = []
    switches: list[Switch] = []
    t = 0.0
    base = np.asarray(hand.bases[m])
    for k, lp in enumerate(best_legs):
        for c in lp:
            if prim_list:
                switches.append(
                    Switch(
                        t=t,
                        duration=s.regrasp_time,
                        pose=prim_list[-1].goal,
                        what=f"{role.manipulator} lifts off and re-establishes contact at "
                        f"{tab.offset[c]:+.4f} m from the top face's centre; the supports hold "
                        "the object",
                        hold_status=SupportStatus(holds[r][0]).name,
                        hold_max_force=float(holds[r][1]),
                    )
                )
                t += s.regrasp_time
            prim_list.append(
                _primitive(
                    template,
                    tab,
                    c,
                    plans,
                    verify.result(r, c),
                    valid[c],
                    base,
                    legs[k],
                    k,
                    t,
                    cost[c],
                )
            )
            t += float(tab.duration[c])
    out["composition"] = Composition(task, True, "", role, prim_list, switches, t, float(total), {})
    return out


class _SupportVerifier:
    """Support-force SOCPs of candidates, on demand, in fixed-size batches; remembers."""

    BATCH = 16

    def __init__(self, plans, scenes, hand, grasps, valid, say, sopts: SupportOptions):
        self.plans, self.scenes, self.hand, self.grasps = plans, scenes, hand, grasps
        self.valid, self.say = valid, say
        self.done: dict = {}  # (role, candidate) → (ok, max force, status name, arrays)
        self.n_checked = 0
        self.unreachable: dict = {}  # role → (n,) bool, by kinematics
        self.fn = functools.partial(support_plans, opts=sopts)

    def checked(self, r, c) -> bool:
        return (r, int(c)) in self.done

    def known(self, r, n):
        ok, force = np.ones(n, bool), np.zeros(n)
        for (rr, c), (o, f, _, _) in self.done.items():
            if rr == r:
                ok[c], force[c] = o, f
        return ok, force

    def status(self, r, c) -> str | None:
        if r in self.unreachable and self.unreachable[r][c]:
            return "SUPPORT_UNREACHABLE"
        d = self.done.get((r, int(c)))
        return None if d is None else d[2]

    def result(self, r, c) -> dict:
        return self.done[(r, int(c))][3]

    def check(self, r, cands) -> None:
        g = jax.tree.map(lambda a: a[r], self.grasps)
        for lo in range(0, len(cands), self.BATCH):
            part = list(cands[lo : lo + self.BATCH])
            idx = np.array(part + [part[0]] * (self.BATCH - len(part)))
            sub = jax.tree.map(lambda a, i=idx: jnp.asarray(a)[i], self.plans)
            sc = jax.tree.map(lambda a, i=idx: a[i], self.scenes)
            sp = self.fn(sub, sc, self.hand, g)
            arrays = {f: np.asarray(getattr(sp, f)) for f in sp._fields if f != "placed"}
            arrays["com"] = np.asarray(sp.placed.com)
            arrays["support_points"] = np.asarray(sp.placed.support_points)
            for q, c in enumerate(part):
                v = self.valid[c]
                st = arrays["status"][q]
                bad = np.flatnonzero(v & (st != SupportStatus.OK))
                ok = bad.size == 0
                name = "" if ok else "SUPPORT_" + SupportStatus(int(st[bad[0]])).name
                mf = float(np.max(arrays["max_force"][q][v]))
                self.done[(r, int(c))] = (ok, mf, name, {k: a[q][v] for k, a in arrays.items()})
            self.n_checked += len(part)
        self.say(f"verified the supports of {self.n_checked} candidate(s)")


def _support_reach(hand, m, supports, legs, contacts, tab, per_segment: int = 8) -> np.ndarray:
    """(n,) bool: every support contact stays in its finger's workspace along the
    candidate's path (sampled ``per_segment`` times per grid interval)."""
    base = np.asarray(hand.bases[m])
    ok = np.ones(tab.n, bool)
    for k, leg in enumerate(legs):
        u = np.linspace(leg.u[0], leg.u[-1], per_segment * (leg.u.size - 1) + 1)
        com = base[:3, 3] + (base[:3, :3] @ np.stack([0 * u, u, np.full_like(u, leg.v)])).T
        R = leg.poses[0][:3, :3]
        good = np.ones(u.size, bool)
        for j, i in enumerate(supports):
            pts = jnp.asarray(com + R @ contacts[j])
            uv, _ = jax.vmap(lambda p, b=hand.bases[i]: point_to_plane(b, p))(pts)
            prm, e = finger_params(hand, i), hand.elbows[i]
            _, reach = jax.vmap(lambda x, prm=prm, e=e: inverse_kinematics(prm, x, e))(uv)
            good &= np.asarray(reach)
        rows = np.flatnonzero(tab.leg == k)
        lo = np.minimum(tab.u_start[rows], tab.u_end[rows])
        hi = np.maximum(tab.u_start[rows], tab.u_end[rows])
        tol = 1e-12 + 1e-9 * np.abs(u).max()
        inside = (u[None, :] >= lo[:, None] - tol) & (u[None, :] <= hi[:, None] + tol)
        ok[rows] = ~np.any(inside & ~good[None, :], axis=1)
    return ok


def _static_holds(hand, grasps, mass, supports, R, sopts):
    """Per role: (SupportStatus, max force) of the supports alone holding the object at
    rest with orientation R (3, 3) (body-frame contacts rotated into the hand frame)."""
    n_roles = grasps.contacts.shape[0]
    g = jnp.asarray(hand.gravity)
    R = jnp.asarray(R)
    Q = R @ jax.vmap(jax.vmap(contact_frame))(grasps.normals)
    pr = SupportProblem(
        p=grasps.contacts @ R.T,
        Q=Q,
        mu=grasps.mu,
        wrench=jnp.broadcast_to(jnp.concatenate([mass * g, jnp.zeros(3)]), (n_roles, 6)),
        plane_normal=jnp.broadcast_to(
            jnp.stack([plane_normal(hand.bases[i]) for i in supports]), (n_roles, len(supports), 3)
        ),
    )
    sol = solve_support(pr, sopts.out_of_plane, solver=sopts.solver)
    st = np.asarray(support_status(sol.socp_status))
    return [(int(st[r]), float(sol.max_force[r])) for r in range(n_roles)]


def _shortest_path(tab, k, pairs, feasible, cost, N, s, max_primitives=None):
    """Cheapest chain of feasible segments 0 → N of leg k with ≤ max_primitives pieces
    (default ``s.max_primitives``)."""
    seg_best = {}
    for p, (i, j) in enumerate(pairs):
        idx = np.flatnonzero((tab.leg == k) & (tab.segment == p) & feasible)
        if idx.size:
            c = idx[np.argmin(cost[idx])]
            seg_best[(i, j)] = (cost[c], int(c))
    P = s.max_primitives if max_primitives is None else max_primitives
    inf = math.inf
    D = np.full((P + 1, N + 1), inf)
    back = {}
    D[0, 0] = 0.0
    for q in range(1, P + 1):
        for j in range(1, N + 1):
            for i in range(j):
                if (i, j) in seg_best and D[q - 1, i] < inf:
                    val = (
                        D[q - 1, i]
                        + seg_best[(i, j)][0]
                        + (s.w_time * s.regrasp_time if q > 1 else 0)
                    )
                    if val < D[q, j]:
                        D[q, j] = val
                        back[(q, j)] = i
    q = int(np.argmin(D[:, N]))
    if not np.isfinite(D[q, N]):
        return None
    path, j = [], N
    while q > 0:
        i = back[(q, j)]
        path.append(seg_best[(i, j)][1])
        j, q = i, q - 1
    return path[::-1]


def _explain(tab, k, pairs, legs, steps_ok, st, valid, verify, r, s, feasible, hits, x, limit):
    """Why leg k cannot be composed: the furthest split point reached within ``limit``
    primitives and what stops it there (x: (n, steps) planned object x)."""
    reach = {0}
    for _ in range(limit):  # one more primitive per pass
        new = set()
        for p, (i, j) in enumerate(pairs):
            if i in reach and np.any((tab.leg == k) & (tab.segment == p) & feasible):
                new.add(j)
        reach |= new
    far = max(reach)
    u = legs[k].u
    if far == len(u) - 1:
        return (
            f"the goal needs more than {limit} primitive(s) (search.max_primitives, or one "
            "if the supports cannot hold the object alone)"
        )
    starts = [p for p, (i, _) in enumerate(pairs) if i == far]
    counts: dict[str, int] = {}
    first_u = []
    for c in np.flatnonzero((tab.leg == k) & np.isin(tab.segment, starts)):
        if not steps_ok[c]:
            f = _first_failure(st[c], valid[c])
            if f < 0:  # every LP solved: the finger passes through the box or the palm
                f = int(np.flatnonzero(hits[c] & valid[c])[0])
                name = "COLLISION"
            else:
                name = StepStatus(int(st[c, f])).name
            first_u.append(x[c, f])  # where the object is at that step
        elif tab.too_long[c]:
            name = "TOO_LONG"
        else:
            name = verify.status(r, c)
            if not name:
                continue
        counts[name] = counts.get(name, 0) + 1
    if not counts:
        return "no candidate primitive is feasible"
    top = max(counts, key=lambda name: counts[name])
    msg = (
        f"impossible: the object can be moved {abs(u[far] - u[0]):.4g} m of the "
        f"{abs(u[-1] - u[0]):.4g} m asked, and from there every candidate fails, most "
        f"often {top} ({_STATUS_MEANING.get(top, '')}: {counts[top]} of "
        f"{sum(counts.values())})"
    )
    if first_u and top in ("UNREACHABLE", "SINGULAR", "COLLISION"):
        msg += f", first at planar x = {np.median(first_u):.4g} m"
    return msg


def with_path(
    cfg: Config, x0: float, x1: float, duration: float | None = None, contact_x=None
) -> Config:
    """The planar primitive ``cfg`` moved to run x0 → x1 (COM x, one segment), with its
    duration and top-face contact x replaced when given."""
    prim = {"waypoints": [x0, x1]}
    if duration is not None:
        prim["durations"] = [duration]
    update = {
        "object": cfg.object.model_copy(update={"position": (x0, cfg.object.position[1])}),
        "primitive": cfg.primitive.model_copy(update=prim),
    }
    if contact_x is not None:
        update["contact"] = cfg.contact.model_copy(
            update={"position": (contact_x, cfg.contact.position[1])}
        )
    return cfg.model_copy(update=update)


def _primitive(template, tab, c, plans, S, valid, base, leg, k, t0, cost):
    v = np.asarray(valid)
    P = {f: np.asarray(a)[c][v] for f, a in plans.steps().items()}
    u0, u1, T, off = (float(x[c]) for x in (tab.u_start, tab.u_end, tab.duration, tab.offset))
    R = leg.poses[0][:3, :3]
    start = pose(base[:3, 3] + base[:3, :3] @ np.array([0.0, u0, leg.v]), R)
    goal = pose(base[:3, 3] + base[:3, :3] @ np.array([0.0, u1, leg.v]), R)
    cfg = with_path(template, u0, u1, T, off)
    # The candidate's own primitive (the batch's row c), on the grid of its duration.
    prim = jax.tree.map(lambda a: a[c], plans.model.primitive)
    model = make_model(prim, dataclasses.replace(plans.model.options, n_steps=None))
    cdef = P["c_defined"]
    cr = (
        (float(np.min(P["c"][cdef])), float(np.max(P["c"][cdef])))
        if cdef.any()
        else (math.nan,) * 2
    )
    return ComposedPrimitive(
        kind=template.primitive.kind,
        leg=k,
        t_start=t0,
        duration=T,
        start=start,
        goal=goal,
        contact=np.array([off, template.contact.position[1]]),
        speed=abs(u1 - u0) / T,
        config=cfg,
        model=model,
        plan=P,
        support=S,
        peak_torque=float(np.abs(P["tau"]).max()),
        c_range=cr,
        max_support_force=float(S["max_force"].max()),
        cost=float(cost),
    )


def compose_skill(cfg: SkillConfig, hc: HandConfig, progress=None) -> Composition:
    """:func:`compose` of the config's own skill task."""
    return compose(cfg.task(), cfg, hc, progress)


def task_legs(task: Task, hc: HandConfig, cfg: SkillConfig, finger: str):
    """The task's legs in ``finger``'s plane (for :func:`candidates`); ValueError with
    the reason if that finger cannot manipulate it."""
    hand = hc.hand_arrays()
    m = hand.names.index(finger)
    legs, why = _manipulator_legs(task, hand, m, cfg.object.size[1], cfg.search.grid)
    if legs is None:
        raise ValueError(f"{finger} cannot manipulate this task: {why}")
    return hand, m, legs
