"""Skills composed from primitives: tasks, the batched composer, execution, hand scores.

References independent of the composer: an exhaustive enumeration of split points for
its shortest path, and per-candidate :func:`ihm_jax.planner.plan` +
:func:`ihm_jax.hand.plan3d.support_plan` calls (no batching, no laziness) for the
optimum over a small grid.
"""

import dataclasses
import itertools
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from ihm_jax.config import ConfigError
from ihm_jax.hand.model import Grasp
from ihm_jax.hand.plan3d import support_plan
from ihm_jax.hand.support import SupportStatus
from ihm_jax.planner import StepStatus, plan
from ihm_jax.skills import compose, skill_preset, skill_task, translation_task
from ihm_jax.skills.composer import (
    CandidateTable,
    _manipulator_legs,
    _planar_config,
    _shortest_path,
    _support_contacts,
)
from ihm_jax.skills.config import parse_skill_config
from ihm_jax.skills.task import Task, pose

# A small grid: one compiled shape (128 steps) for the whole module.
SEARCH = {
    "grid": 4,
    "speeds": [0.03],
    "contact_offsets": [-0.5, 0.0, 0.5],
    "support_spreads": [0.4, 0.8],
    "max_duration": 1.0,
}


def _cfg(kind="shift", **search):
    return parse_skill_config({"skill": {"kind": kind}, "search": SEARCH | search})


@pytest.fixture(scope="module")
def setup():
    cfg = _cfg()
    _, hc = skill_preset("shift")
    return cfg, hc


@pytest.fixture(scope="module")
def there_and_back(setup):
    cfg, hc = setup
    task = translation_task((0, 0.05, 0.015), [[0, 0.012, 0], [0, -0.02, 0]], name="tb")
    return compose(task, cfg, hc)


# ---------------------------------------------------------------- tasks and configs


def test_task_rejects_bad_poses():
    g = np.stack([np.eye(4)] * 2)
    with pytest.raises(ValueError, match="shape"):
        Task(np.eye(4)[None])
    bad = g.copy()
    bad[1, 0, 3] = np.nan
    with pytest.raises(ValueError, match=r"poses\[1\] is not finite"):
        Task(bad)
    bad = g.copy()
    bad[0, :3, :3] *= 2
    with pytest.raises(ValueError, match="SO"):
        Task(bad)
    with pytest.raises(ValueError, match="unknown skill"):
        skill_task("twirl")
    with pytest.raises(ValueError, match="distance"):
        skill_task("shift", -0.01)


def test_skill_config_errors_name_the_field():
    with pytest.raises(ConfigError, match=r"skill\.kind"):
        parse_skill_config({"skill": {"kind": "twirl"}})
    with pytest.raises(ConfigError, match=r"search\.grdi"):
        parse_skill_config({"skill": {"kind": "shift"}, "search": {"grdi": 3}})
    with pytest.raises(ConfigError, match="min_duration"):
        parse_skill_config({"skill": {"kind": "shift"}, "search": {"min_duration": 4.0}})
    with pytest.raises(ConfigError, match="c_range"):
        parse_skill_config({"skill": {"kind": "shift"}, "hand": {"c_range": [1.0, 0.0]}})


def test_skills_move_the_way_their_names_say():
    for kind, sign in (("shift", 1), ("palm-to-finger", 1), ("finger-to-palm", -1)):
        t = skill_task(kind, 0.02, height=0.03)
        d = t.poses[1, :3, 3] - t.poses[0, :3, 3]
        assert np.allclose(d, [0, sign * 0.02, 0]) and t.poses[0, 2, 3] == 0.015


# ---------------------------------------------------------------- the shortest path


@pytest.mark.parametrize("seed", range(6))
def test_shortest_path_matches_exhaustive_enumeration(seed):
    rng = np.random.default_rng(seed)
    N, options = 5, 3
    s = parse_skill_config(
        {"skill": {"kind": "shift"}, "search": {"grid": N, "max_primitives": 3}}
    ).search
    pairs = [(i, j) for i in range(N) for j in range(i + 1, N + 1)]
    rows = np.array([(0, p, i, j) for p, (i, j) in enumerate(pairs) for _ in range(options)])
    zero, n = np.zeros(len(rows)), len(rows)
    tab = CandidateTable(*rows.T, *(zero.astype(int),) * 2, *(zero,) * 4, np.zeros(n, bool))
    feasible = rng.random(n) < 0.5
    cost = rng.random(n) * 3
    path = _shortest_path(tab, 0, pairs, feasible, cost, N, s)
    best = math.inf
    for q in range(0, s.max_primitives):  # q interior split points
        for cuts in itertools.combinations(range(1, N), q):
            pts = (0, *cuts, N)
            total = q * s.w_time * s.regrasp_time
            for a, b in itertools.pairwise(pts):
                idx = np.flatnonzero((tab.start == a) & (tab.end == b) & feasible)
                total += cost[idx].min() if idx.size else math.inf
            best = min(best, total)
    if not math.isfinite(best):
        assert path is None
    else:
        got = sum(cost[c] for c in path) + (len(path) - 1) * s.w_time * s.regrasp_time
        assert len(path) <= s.max_primitives and got == pytest.approx(best, rel=1e-12)
        ends = [(int(tab.start[c]), int(tab.end[c])) for c in path]
        assert ends[0][0] == 0 and ends[-1][1] == N
        assert all(a[1] == b[0] for a, b in itertools.pairwise(ends))


# ---------------------------------------------------------------- composition


def test_composed_task_chains_continuously(there_and_back):
    comp = there_and_back
    assert comp.feasible, comp.reason
    prims = comp.primitives
    assert len(prims) >= 2 and len(comp.switches) == len(prims) - 1
    for a, b in itertools.pairwise(prims):
        assert np.allclose(a.goal, b.start, atol=1e-12)
        # the planned object is at rest at both ends of every primitive
        for p in (a, b):
            assert np.abs(p.plan["object_vel"][[0, -1]]).max() < 1e-9
            assert np.abs(p.plan["object_acc"][[0, -1]]).max() < 1e-6
        # the planned poses meet at the switch
        assert np.allclose(a.plan["object_pose"][-1], b.plan["object_pose"][0], atol=1e-12)
    for sw, a, b in zip(comp.switches, prims[:-1], prims[1:]):
        assert sw.t == pytest.approx(a.t_start + a.duration)
        assert b.t_start == pytest.approx(sw.t + sw.duration)
        assert sw.hold_status == "OK"
    assert np.allclose(prims[0].start, comp.task.poses[0])
    assert np.allclose(prims[-1].goal, comp.task.poses[-1], atol=1e-12)
    assert comp.total_time == pytest.approx(prims[-1].t_start + prims[-1].duration)


def test_every_primitive_in_a_plan_is_feasible(there_and_back):
    for p in there_and_back.primitives:
        assert np.all(p.plan["status"] == StepStatus.OK)
        assert np.all(p.support["status"] == SupportStatus.OK)
        assert np.all(p.support["cone_margin"] >= -1e-7)


def test_a_long_task_is_split_and_reaches_further_than_one_primitive(setup):
    cfg, hc = setup
    cfg = _cfg(max_duration=0.5, speeds=[0.03])  # at most 15 mm per primitive
    comp = compose(skill_task("palm-to-finger", 0.04, height=0.03), cfg, hc)
    assert comp.feasible, comp.reason
    assert len(comp.primitives) >= 3
    assert all(p.duration <= 0.5 + 1e-12 for p in comp.primitives)


def test_transmission_range_is_respected(setup):
    _, hc = setup
    cfg = parse_skill_config(
        {"skill": {"kind": "shift"}, "search": SEARCH, "hand": {"c_range": [0.5, 2.0]}}
    )
    comp = compose(cfg.task(), cfg, hc)
    assert comp.feasible, comp.reason
    for p in comp.primitives:
        c = p.plan["c"][p.plan["c_defined"]]
        assert c.size and c.min() >= 0.5 - 1e-6 and c.max() <= 2.0 + 1e-6


def test_impossible_task_beyond_reach_is_reported_with_the_reason(setup):
    cfg, hc = setup
    comp = compose(skill_task("palm-to-finger", 0.25, height=0.03), cfg, hc)
    assert not comp.feasible and comp.primitives == []
    assert "impossible" in comp.reason and "UNREACHABLE" in comp.reason
    assert "workspace" in comp.reason


def test_motion_out_of_every_plane_is_impossible(setup):
    cfg, hc = setup
    task = translation_task((0, 0.05, 0.015), [[0.01, 0.0, 0.0]])  # along the plane normal
    comp = compose(task, cfg, hc)
    assert not comp.feasible
    assert "off its plane" in comp.reason and comp.stats["candidates_planned"] == 0


def test_composer_optimum_matches_per_candidate_reference(setup):
    """The batched, lazy search finds the cheapest composition that one plan() and one
    support_plan() per candidate, over every split, find."""
    cfg, hc = setup
    cfg = _cfg(grid=2, contact_offsets=[-1.0, 0.0, 1.0])
    task = skill_task("shift", 0.01, height=0.03)
    comp = compose(task, cfg, hc)
    s, o = cfg.search, cfg.object
    hand = hc.hand_arrays()
    legs, _ = _manipulator_legs(task, hand, 0, o.size[1], s.grid)
    u = legs[0].u
    template = _planar_config(cfg, hc, hand, 0, float(u[0]), legs[0].v)
    opts = dataclasses.replace(template.options(), n_steps=128)
    seg = {}
    for spread in s.support_spreads:
        contacts, _ = _support_contacts(hand, 0, (1, 2), legs, *o.size, o.depth, spread)
        grasp = Grasp(
            contacts=np.asarray(contacts),
            normals=np.tile([0.0, 0.0, 1.0], (2, 1)),
            mu=np.full(2, 0.9),
            depth=np.asarray(o.depth),
            manipulator=0,
            supports=(1, 2),
        )
        for i, j in [(0, 1), (1, 2), (0, 2)]:
            T = abs(u[j] - u[i]) / s.speeds[0]
            if T > s.max_duration:
                continue
            T = math.ceil(max(T, s.min_duration) / s.dt - 1e-9) * s.dt
            for off in s.contact_offsets:
                c = template.model_copy(
                    update={
                        "object": template.object.model_copy(update={"position": (u[i], 0.015)}),
                        "contact": template.contact.model_copy(
                            update={"position": (off * o.size[0] / 2, 0.015)}
                        ),
                        "primitive": template.primitive.model_copy(
                            update={"waypoints": [u[i], u[j]], "durations": [T]}
                        ),
                    }
                )
                prim = c.primitive_arrays()
                p = plan(prim, opts)
                v = np.asarray(p.valid)
                ok = np.all(np.asarray(p.status)[v] == 0)
                sp = support_plan(p, prim.scene, hand, grasp)
                ok &= bool(np.all(np.asarray(sp.status)[v] == 0))
                cost = T + np.abs(np.asarray(p.tau)[v]).max()
                if ok:
                    key = (spread, i, j)
                    seg[key] = min(seg.get(key, math.inf), cost)
    best = math.inf
    for spread in s.support_spreads:
        one = seg.get((spread, 0, 2), math.inf)
        two = seg.get((spread, 0, 1), math.inf) + seg.get((spread, 1, 2), math.inf)
        best = min(best, one, two + s.regrasp_time * s.w_time)
    assert comp.feasible and math.isfinite(best)
    assert comp.cost == pytest.approx(best, rel=1e-9)


# ---------------------------------------------------------------- execution and scores


def test_task_executes_in_mujoco_with_replanning_between_primitives(there_and_back, setup):
    from ihm_jax.skills.execution import execute

    cfg, _ = setup
    out = execute(there_and_back, cfg)
    assert out.completed and len(out.primitives) == len(there_and_back.primitives)
    for a, b in zip(out.primitives[:-1], out.primitives[1:]):
        assert b.start_x == a.final_pose[0]  # re-planned from the simulated end
    assert out.final_position_error < 1e-3  # the thesis's sliding target, per task
    assert all(o.final_error < 1e-3 for o in out.primitives)
    goal = there_and_back.task.poses[-1][:3, 3]
    assert np.linalg.norm(out.final_pose[:3, 3] - goal) == pytest.approx(out.final_position_error)


@pytest.fixture(scope="module")
def shift_comp(setup):
    cfg, hc = setup
    comp = compose(cfg.task(), cfg, hc)
    assert comp.feasible and len(comp.primitives) == 1
    return comp


def test_a_skill_executes_on_the_whole_hand_in_3d(setup, shift_comp):
    """The shift on the 3-D hand (supports as bodies, the object free): the object ends
    on the task's goal within 2 mm and 0.02 rad, every finger in contact throughout the
    motion, the supports' mean forces those of the SOCP within 10 %."""
    from ihm_jax.skills.execution3d import execute_hand

    cfg, hc = setup
    out = execute_hand(shift_comp, cfg, hc)
    assert out.completed and out.success
    assert out.final_position_error <= 2e-3 and out.final_orientation_error <= 0.02
    goal = shift_comp.task.poses[-1][:3, 3]
    assert np.linalg.norm(out.final_pose[:3, 3] - goal) == pytest.approx(out.final_position_error)
    s = json.loads(json.dumps(out.summary()))
    assert s["success"] is True and s["model"] == "hand3d"
    (ph,) = s["phases"]
    assert ph["what"] == "primitive" and ph["finite"]
    for f in ph["fingers"]:
        if f["role"] == "support":
            assert f["force_error"] <= 0.10, f


def test_a_skill_without_a_support_finger_fails_on_the_hand(setup, shift_comp):
    """A planted failure: one support finger cannot touch the object; the same plan and
    controller are reported failed, never a success."""
    from ihm_jax.skills.execution3d import execute_hand

    cfg, hc = setup
    out = execute_hand(shift_comp, cfg, hc, without=("support_front",))
    assert not out.success
    assert out.summary()["success"] is False


def test_execute_refuses_an_infeasible_composition(setup):
    from ihm_jax.skills.execution import execute

    cfg, hc = setup
    comp = compose(skill_task("palm-to-finger", 0.25, height=0.03), cfg, hc)
    with pytest.raises(ValueError, match="not feasible"):
        execute(comp, cfg)
    from ihm_jax.skills.execution3d import execute_hand

    with pytest.raises(ValueError, match="not feasible"):
        execute_hand(comp, cfg, hc)


def _write_skill(tmp_path, kind="shift", extra=""):
    lines = [f'[skill]\nkind = "{kind}"\n{extra}\n[search]']
    for k, v in SEARCH.items():
        lines.append(f"{k} = {json.dumps(v)}")
    path = tmp_path / "skill.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_skill_cli_writes_plan_figures_and_outcome(tmp_path):
    from ihm_jax.cli import main

    out = tmp_path / "out"
    assert main(["skill", "shift", str(_write_skill(tmp_path)), "--out", str(out), "--quiet"]) == 0
    names = {p.name for p in out.iterdir()}
    assert {"composition.json", "plan.npz", "simulation.json", "summary.json"} <= names
    assert {"composition.png", "simulation.png", "frames.png", "animation.gif"} <= names
    comp = json.loads((out / "composition.json").read_text())
    assert comp["feasible"] and comp["primitives"][0]["manipulator"] == "manipulator"
    sim = json.loads((out / "simulation.json").read_text())
    assert sim["completed"] and len(sim["primitives"]) == len(comp["primitives"])
    # The workflow is a library call the command only wraps: the same composition and
    # plan, without the simulation's files when it is not asked for.
    from ihm_jax.skills.config import load_skill_config
    from ihm_jax.skills.report import run_skill

    path = tmp_path / "skill.toml"
    lib = tmp_path / "lib"
    s = run_skill(*load_skill_config(path), lib, simulate=False, figures=False, label=str(path))
    assert s["feasible"] and s["files"] == ["composition.json", "plan.npz"]
    assert {p.name for p in lib.iterdir()} == {"composition.json", "plan.npz", "summary.json"}
    lib_comp = json.loads((lib / "composition.json").read_text())
    for d in (lib_comp, comp):
        d["search"].pop("seconds", None)
    assert lib_comp == comp
    a, b = np.load(lib / "plan.npz"), np.load(out / "plan.npz")
    assert sorted(a.files) == sorted(b.files)
    for k in a.files:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_skill_cli_impossible_and_bad_config(tmp_path):
    from ihm_jax.cli import main

    out = tmp_path / "far"
    cfg = _write_skill(tmp_path, "palm-to-finger", "distance = 0.25")
    assert main(["skill", "palm-to-finger", str(cfg), "--out", str(out), "--quiet"]) == 1
    comp = json.loads((out / "composition.json").read_text())
    assert not comp["feasible"] and "UNREACHABLE" in comp["reason"]
    assert main(["skill", "shift", str(cfg), "--out", str(tmp_path / "x")]) == 2  # kind mismatch
    bad = tmp_path / "bad.toml"
    bad.write_text('[skill]\nkind = "shift"\ndistance = -1\n')
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "ihm_jax.cli",
            "skill",
            "shift",
            str(bad),
            "--out",
            str(tmp_path / "bad_out"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and "skill.distance" in r.stderr
    assert not (tmp_path / "bad_out").exists()


def test_score_compares_hands_side_by_side(tmp_path):
    from pathlib import Path

    from ihm_jax.cli import main

    root = Path(__file__).resolve().parents[1] / "configs" / "hands"
    out = tmp_path / "score"
    args = ["score", str(root / "three_finger.toml"), str(root / "three_finger_short.toml")]
    args += ["--names", "default", "short", "--config", str(_write_skill(tmp_path))]
    assert main([*args, "--out", str(out), "--quiet"]) == 0
    table = json.loads((out / "score.json").read_text())
    assert [t["hand"] for t in table] == ["default", "short"]
    for t in table:
        assert len(t["tasks"]) == 9
        assert t["score"] == pytest.approx(np.mean([r["success"] for r in t["tasks"]]))
        for r in t["tasks"]:
            assert r["success"] or r["reason"]
    md = (out / "score.md").read_text()
    assert "| skill | object | default | short |" in md and (out / "score.png").exists()
    # the shorter fingers cannot carry every task the default hand does
    assert table[1]["score"] < table[0]["score"]


def test_pose_helper():
    g = pose([1, 2, 3])
    assert np.allclose(g[:3, 3], [1, 2, 3]) and np.allclose(g[:3, :3], np.eye(3))


@pytest.mark.parametrize("kind", ["shift", "palm-to-finger", "finger-to-palm"])
def test_example_configs_are_the_built_in_presets(kind):
    from pathlib import Path

    from ihm_jax.skills.config import load_skill_config

    root = Path(__file__).resolve().parents[1] / "configs" / "skills"
    a, _ = load_skill_config(root / f"{kind.replace('-', '_')}.toml")
    b, _ = skill_preset(kind)
    assert np.array_equal(a.task().poses, b.task().poses)
    assert (a.object, a.contact, a.search, a.simulation) == (
        b.object,
        b.contact,
        b.search,
        b.simulation,
    )


def test_primitive_costs_add_up_to_the_composition_cost(setup):
    """With a support-force weight and the spreads in reverse order, every primitive's
    cost is its own role's, and they (plus the switches) sum to the total."""
    _, hc = setup
    cfg = _cfg(w_force=1.0, support_spreads=[0.8, 0.4])
    task = translation_task((0, 0.05, 0.015), [[0, 0.012, 0], [0, -0.02, 0]])
    comp = compose(task, cfg, hc)
    assert comp.feasible, comp.reason
    s = cfg.search
    for p in comp.primitives:
        want = s.w_time * p.duration + s.w_torque * p.peak_torque + p.max_support_force
        assert p.cost == pytest.approx(want, rel=1e-9)
    total = sum(p.cost for p in comp.primitives) + s.w_time * s.regrasp_time * len(comp.switches)
    assert comp.cost == pytest.approx(total, rel=1e-12)


def test_score_uses_each_skills_own_distance(setup):
    from ihm_jax.skills.score import score_hand
    from ihm_jax.skills.task import SKILL_DEFAULTS

    _, hc = setup
    base = parse_skill_config({"skill": {"kind": "shift", "distance": 0.002}, "search": SEARCH})
    sc = score_hand(hc, "default", base)
    for r in sc.rows:
        assert r["distance_m"] == pytest.approx(SKILL_DEFAULTS[r["skill"]][0])
