"""Benchmark: the skill composer's batched candidate search against a per-candidate loop.

Peers side by side in one run, on the same candidates (the built-in shift task's grid
on the default hand):

- the composer's evaluation: every candidate primitive in one ``plan_batch`` call, the
  support SOCPs of the few candidates on a best path in fixed-size vmapped batches;
- the loop a user would write today: one ``plan`` call per candidate (same static grid,
  so one compiled program), and one ``support_plan`` call per candidate the composer
  verified, on the first ``--peer`` candidates, rate extrapolated.

Their results are compared (max |Δτ| over all steps, equal statuses). Also the whole
``compose`` time per task (compile excluded) for the three built-in skills.

    python -m experiments.bench_skills [--peer 100] [--out DIR]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

from experiments._bench_common import host_info, jax_info, log, markdown_table  # noqa: E402
from ihm_jax.io import write_bytes, write_json  # noqa: E402
from ihm_jax.planner import plan, plan_batch  # noqa: E402
from ihm_jax.skills import SKILLS, compose_skill, skill_preset  # noqa: E402
from ihm_jax.skills import composer as C  # noqa: E402


def _candidates(cfg, hc):
    """The composer's batched candidate primitives for the config's task."""
    hand, m, legs = C.task_legs(cfg.task(), hc, cfg, hc.grasp.manipulator)
    cand = C.candidates(cfg, hc, hand, m, legs)
    return legs, cand.prims, cand.opts


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--peer", type=int, default=100, help="candidates planned one by one")
    ap.add_argument("--out", default="results/bench_skills")
    args = ap.parse_args(argv)
    cfg, hc = skill_preset("shift")
    _, prims, opts = _candidates(cfg, hc)
    n = int(prims.waypoints.shape[0])
    log(f"{n} candidates, {opts.n_steps} steps each")
    p = plan_batch(prims, opts)
    p.tau.block_until_ready()
    t0 = time.perf_counter()
    p = plan_batch(prims, opts)
    p.tau.block_until_ready()
    t_batch = time.perf_counter() - t0
    k = min(args.peer, n)
    one = jax.tree.map(lambda a: a[0], prims)
    plan(one, opts).tau.block_until_ready()  # compile once
    t0 = time.perf_counter()
    taus, sts = [], []
    for i in range(k):
        q = plan(jax.tree.map(lambda a, i=i: a[i], prims), opts)
        taus.append(np.asarray(q.tau))
        sts.append(np.asarray(q.status))
    t_loop = (time.perf_counter() - t0) / k * n
    d_tau = float(np.max(np.abs(np.stack(taus) - np.asarray(p.tau)[:k])))
    same = bool(np.array_equal(np.stack(sts), np.asarray(p.status)[:k]))
    rows = [
        ["batched `plan_batch`", f"{t_batch:.3f}", f"{n / t_batch:,.0f}", "1.0", "—"],
        [
            f"`plan` per candidate ({k} timed)",
            f"{t_loop:.3f}",
            f"{n / t_loop:,.0f}",
            f"{t_loop / t_batch:.1f}",
            f"max abs Δτ {d_tau:.1e} N m, statuses equal: {same}",
        ],
    ]
    compose_rows = []
    for kind in SKILLS:
        c, h = skill_preset(kind)
        compose_skill(c, h)  # warm (compiled shapes shared)
        t0 = time.perf_counter()
        comp = compose_skill(c, h)
        dt = time.perf_counter() - t0
        compose_rows.append(
            [
                kind,
                str(comp.stats["candidates_planned"]),
                str(comp.stats["support_checked"]),
                str(len(comp.primitives)),
                f"{dt:.2f}",
            ]
        )
    out = Path(args.out)
    res = {
        "host": host_info(["jax", "jaxlib", "mujoco"]),
        "jax": jax_info(),
        "candidates": n,
        "n_steps": opts.n_steps,
        "batched_s": t_batch,
        "loop_s_extrapolated": t_loop,
        "speedup": t_loop / t_batch,
        "max_abs_tau_difference": d_tau,
        "statuses_equal": same,
        "compose": compose_rows,
    }
    write_json(out / "bench_skills.json", res)
    md = markdown_table(
        ["peer", "time for all candidates [s]", "candidates/s", "× batched", "agreement"], rows
    )
    md += "\n" + markdown_table(
        ["skill", "candidates planned", "support-checked", "primitives", "compose [s]"],
        compose_rows,
    )
    write_bytes(out / "bench_skills.md", md.encode())
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
