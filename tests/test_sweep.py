"""Sweeps: spec validation, on-device expansion, chunked/sharded/multi-process runs, resume.

References: each variant re-built through the config's own validation path
(``parse_config`` with the field substituted) and planned by ``plan`` one at a time;
``itertools.product`` for the grid order; a one-device, one-process, one-shot run of
the same spec for every other way of running it (bit for bit).
"""

from __future__ import annotations

import itertools
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import zarr

from ihm_jax.config import config_toml, parse_config
from ihm_jax.design.metrics import metrics_of_plan
from ihm_jax.planner import StepStatus, plan
from ihm_jax.presets import preset_config
from ihm_jax.sweep import RunOptions, SpecError, field_values, parse_spec, run_sweep
from ihm_jax.sweep.expand import config_values, sweep_options
from ihm_jax.sweep.report import summarize, write_report

ROOT = Path(__file__).resolve().parents[1]


def _base(tmp: Path, dt: float = 0.02) -> Path:
    data = preset_config("sliding").model_dump(exclude_defaults=True)
    data["primitive"]["dt"] = dt
    path = tmp / "base.toml"
    path.write_text(config_toml(data))
    return path


SPEC = """
[sweep]
base = "base.toml"
samples = 24
seed = 7
outputs = "{outputs}"

[vary]
"contact.mu_finger" = {{ values = [0.02, 0.9] }}    # 0.02: every variant infeasible
"object.mass" = {{ uniform = [0.03, 0.08] }}
"contact.mu_ground" = {{ log_uniform = [0.05, 0.3] }}
"primitive.durations[1]" = {{ linspace = [0.4, 0.6, 2] }}
"""


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sweep")
    _base(tmp)
    for outputs in ("summary", "full"):
        (tmp / f"{outputs}.toml").write_text(SPEC.format(outputs=outputs))
    return tmp


@pytest.fixture(scope="module")
def spec(folder):
    return parse_spec((folder / "summary.toml").read_text(), root=folder)


@pytest.fixture(scope="module")
def reference(spec, folder):
    """One device, one process, chunk = micro = 32: the run the others must reproduce."""
    out = folder / "ref"
    r = run_sweep(spec, out, RunOptions(micro=32, chunk=32, progress=False))
    assert r.complete and r.planned == 3
    return _read(r.path)


def _read(store) -> dict[str, np.ndarray]:
    g = zarr.open_group(store, mode="r")
    return {k: np.asarray(g[k][:]) for k in g.array_keys()}


def _same(a: dict, b: dict) -> bool:
    keys = set(a) - {"done"}
    assert keys == set(b) - {"done"}
    return all(np.array_equal(a[k], b[k], equal_nan=True) for k in keys)


# --- the spec -----------------------------------------------------------------------


def _bad(text: str, tmp: Path, match: str):
    _base(tmp)
    with pytest.raises(SpecError, match=match):
        parse_spec(text, root=tmp)


@pytest.mark.parametrize(
    "vary, match",
    [
        ('"object.mas" = { uniform = [0.1, 0.2] }', r"object\.mas.*did you mean object\.mass"),
        ('"primitive.dt" = { values = [0.01] }', r"primitive\.dt: cannot vary.*time grid"),
        ('"primitive.waypoints[0]" = { values = [0.05] }', r"tied to object\.position\[0\]"),
        ('"object.mass" = { uniform = [-0.1, 0.2] }', r"object\.mass = -0\.1: object\.mass"),
        ('"object.mass" = { uniform = [0.2, 0.1] }', r"lo < hi"),
        ('"object.mass" = { uniform = [0.1, 0.2], values = [1.0] }', r"exactly one"),
        ('"object.mass" = { linspace = [0.1, 0.2, 0] }', r"vary\.object\.mass\.linspace"),
        ('"object.inertia" = { values = [1e-5] }', r"leaves it at its default"),
        ('"contact.mu_finger" = { values = [-0.5] }', r"contact\.mu_finger = -0\.5"),
        ('"primitive.durations[0]" = { log_uniform = [0.0, 1.0] }', r"log_uniform"),
        ('"robust.friction_safety[0]" = { uniform = [0.5, 2.0] }', r"greater than or equal to 1"),
        ('"robust.friction_safety[1]" = { values = [1.5] }', r"sliding's ground friction"),
        ('"robust.normal_floor" = { values = [-0.1] }', r"robust\.normal_floor = -0\.1"),
    ],
)
def test_bad_fields_are_named(tmp_path, vary, match):
    _bad(f'[sweep]\nbase = "base.toml"\n[vary]\n{vary}\n', tmp_path, match)


def test_bad_spec_tables(tmp_path):
    _bad(
        '[sweep]\nbase = "base.toml"\nsampels = 3\n[vary]\n"object.mass" = { values = [0.1] }\n',
        tmp_path,
        r"sweep\.sampels: Extra inputs",
    )
    _bad(
        '[sweep]\nbase = "nope.toml"\n[vary]\n"object.mass" = { values = [0.1] }\n',
        tmp_path,
        r"neither a preset",
    )
    _bad(
        '[sweep]\nbase = "base.toml"\nsamples = 4\n[vary]\n"object.mass" = { values = [0.1] }\n',
        tmp_path,
        r"repeats identical variants",
    )
    _bad(
        '[sweep]\nbase = "base.toml"\nsamples = 4294967296\n[vary]\n'
        '"object.mass" = { uniform = [0.1, 0.2] }\n',
        tmp_path,
        r"at most",
    )
    _bad('[sweep]\nbase = "base.toml"\n', tmp_path, r"vary: Field required")


def test_bad_spec_is_rejected_before_any_work(tmp_path):
    _base(tmp_path)
    spec = tmp_path / "bad.toml"
    spec.write_text('[sweep]\nbase = "base.toml"\n[vary]\n"object.mass" = { values = [-1.0] }\n')
    out = tmp_path / "out"
    r = subprocess.run(
        [sys.executable, "-m", "ihm_jax.cli", "batch", str(spec), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and "vary.object.mass = -1.0" in r.stderr
    assert not out.exists()


def test_dotted_keys_and_quoted_keys_agree(tmp_path):
    _base(tmp_path)
    a = parse_spec(
        '[sweep]\nbase = "base.toml"\n[vary]\nobject.mass = { values = [0.1] }\n', root=tmp_path
    )
    b = parse_spec(
        '[sweep]\nbase = "base.toml"\n[vary]\n"object.mass" = { values = [0.1] }\n', root=tmp_path
    )
    assert a.fields == b.fields == ("object.mass",)


# --- expansion ----------------------------------------------------------------------


def test_grid_order_and_random_ranges(spec):
    n = spec.n_variants
    assert n == 2 * 2 * 24
    vals = jax.vmap(lambda i: field_values(spec, i))(jnp.arange(n))
    grid = list(itertools.product([0.02, 0.9], [0.4, 0.6]))  # spec order, last fastest
    for i in range(0, n, 5):
        g = grid[i // spec.samples]
        assert float(vals["contact.mu_finger"][i]) == g[0]
        assert float(vals["primitive.durations[1]"][i]) == pytest.approx(g[1], abs=1e-15)
    m, mu = np.asarray(vals["object.mass"]), np.asarray(vals["contact.mu_ground"])
    assert (m >= 0.03).all() and (m < 0.08).all() and np.unique(m).size == n
    assert (mu >= 0.05).all() and (mu < 0.3).all()
    # a log-uniform field is uniform in log: half the draws below the geometric mean
    assert abs(np.mean(mu < np.sqrt(0.05 * 0.3)) - 0.5) < 0.15
    # each variant's values are a function of its index only
    one = field_values(spec, jnp.asarray(37))
    assert all(float(one[f]) == float(vals[f][37]) for f in spec.fields)


def test_float32_and_float64_sweeps_sample_the_same_variants(spec):
    idx = jnp.arange(spec.n_variants)
    v64 = jax.vmap(lambda i: field_values(spec, i))(idx)
    with jax.enable_x64(False):
        v32 = jax.vmap(lambda i: field_values(spec, i))(jnp.arange(spec.n_variants))
        v32 = {f: np.asarray(v) for f, v in v32.items()}
    for f in spec.fields:
        assert v32[f].dtype == np.float32 and np.asarray(v64[f]).dtype == np.float64
        np.testing.assert_allclose(v32[f], np.asarray(v64[f]), rtol=3e-7, atol=0)


def test_overrides_match_the_config_path(spec):
    """Traced overrides give the primitive that a re-validated config gives."""
    i = jnp.asarray(53)
    values = {k: float(v) for k, v in field_values(spec, i).items()}
    data = spec.base.model_dump(exclude_defaults=True)
    data["contact"]["mu_finger"] = values["contact.mu_finger"]
    data["contact"]["mu_ground"] = values["contact.mu_ground"]
    data["object"]["mass"] = values["object.mass"]
    d = list(spec.base.primitive.durations)
    d[1] = values["primitive.durations[1]"]
    data["primitive"]["durations"] = d
    data["finger"].pop("link_inertias", None)  # default inertias follow the masses too
    data["object"].pop("inertia", None)
    cfg = parse_config(data)
    got = cfg.primitive_arrays({k: jnp.asarray(v) for k, v in values.items()})
    want = cfg.primitive_arrays()
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        np.testing.assert_allclose(a, b, rtol=1e-15, atol=0)
    assert float(want.scene.inertia) == pytest.approx(
        values["object.mass"] * (0.05**2 + 0.03**2) / 12, rel=1e-14
    )


def test_robust_fields_reach_the_plan():
    """The [robust] fields are continuous fields: an override sets the scene's safety
    factors and floor, and the plan keeps the floor."""
    cfg = preset_config("rolling")
    assert {"robust.friction_safety[0]", "robust.normal_floor"} <= set(cfg.numeric_fields())
    prim = cfg.primitive_arrays({"robust.friction_safety[1]": 1.4, "robust.normal_floor": 0.3})
    np.testing.assert_array_equal(prim.scene.friction_safety, [1.0, 1.4])
    p = plan(prim, cfg.options())
    assert (np.asarray(p.status) == StepStatus.OK).all()
    assert float(np.min(np.asarray(p.F23)[:, 1])) >= 0.3 - 1e-9
    mu_g = float(prim.scene.mu_ground)
    N = np.asarray(p.F34)[:, 1]
    assert np.all(np.asarray(p.ground_margin) >= (1 - 1 / 1.4) * mu_g * N - 1e-9)


def test_moving_the_start_moves_the_path(tmp_path):
    _base(tmp_path)
    s = parse_spec(
        '[sweep]\nbase = "base.toml"\n[vary]\n'
        '"object.position[0]" = { values = [0.04, 0.06] }\n'
        '"primitive.waypoints[1]" = { values = [0.085] }\n',
        root=tmp_path,
    )
    v = field_values(s, jnp.asarray(1))
    assert float(v["primitive.waypoints[1]"]) == 0.085  # params hold the rule's value
    c = config_values(s, v)
    w = np.asarray(preset_config("sliding").primitive.waypoints)  # start 0.05
    got = np.asarray([float(c[f"primitive.waypoints[{j}]"]) for j in range(w.size)])
    want = np.r_[0.06, 0.085 + 0.01, w[2:] + 0.01]  # the path moves rigidly with the start
    np.testing.assert_allclose(got, want, atol=1e-15)
    assert got[0] == 0.06
    prim = s.base.primitive_arrays(c)
    assert float(prim.scene.start[0]) == 0.06 and float(prim.waypoints[0]) == 0.06


@pytest.mark.parametrize("frame", ["com", "bottom_center"])
def test_derived_quantities_follow_overrides(frame):
    """Default inertias, a bottom-centre contact and a disk's normal, from their formulas."""
    box = preset_config("tipping").model_dump(exclude_defaults=True)
    box["object"].pop("inertia")
    box["finger"].pop("link_inertias")
    box["contact"]["frame"] = frame
    if frame == "com":  # the same corner, from the COM of the 0.05 × 0.03 m box
        box["contact"]["position"] = [-0.025, 0.015]
    cfg = parse_config(box)
    p = cfg.primitive_arrays(
        {
            "object.mass": jnp.asarray(0.2),
            "object.size[1]": jnp.asarray(0.04),
            "finger.link_masses[1]": jnp.asarray(0.4),
            "finger.link_lengths[1]": jnp.asarray(0.06),
        }
    )
    w, h = 0.05, 0.04
    assert float(p.scene.inertia) == pytest.approx(0.2 * (w**2 + h**2) / 12, rel=1e-14)
    assert float(p.scene.finger.i2) == pytest.approx(0.4 * 0.06**2 / 12, rel=1e-14)
    cx, cy = cfg.contact.position
    want = (cx, cy - h / 2) if frame == "bottom_center" else (cx, cy)
    np.testing.assert_allclose(p.scene.contact, want, atol=1e-15)
    disk = preset_config("rolling").model_dump(exclude_defaults=True)
    disk["object"].pop("inertia")
    cfg = parse_config(disk)
    p = cfg.primitive_arrays(
        {"object.size[0]": jnp.asarray(0.03), "contact.position[0]": jnp.asarray(0.01)}
    )
    assert float(p.scene.inertia) == pytest.approx(0.5 * cfg.object.mass * 0.03**2, rel=1e-14)
    n = np.array([0.01, cfg.contact.position[1]])
    np.testing.assert_allclose(p.scene.normal, n / np.linalg.norm(n), atol=1e-15)
    np.testing.assert_allclose(p.scene.size, [0.06, 0.06], atol=1e-15)


# --- runs ---------------------------------------------------------------------------


def test_summaries_equal_one_at_a_time_plans(spec, reference):
    """Every 7th variant: rebuild it from its stored params, plan it alone, compare."""
    opts = sweep_options(spec)
    fields = list(spec.fields)
    for i in range(0, spec.n_variants, 7):
        values = dict(zip(fields, reference["params"][i]))
        prim = spec.base.primitive_arrays({k: jnp.asarray(v) for k, v in values.items()})
        p = plan(prim, opts)
        m = metrics_of_plan(p, jnp.sum(prim.durations), opts.dt)
        st = np.asarray(p.status)[np.asarray(p.valid)]
        want = StepStatus.OK if (st == 0).all() else st[np.flatnonzero(st)[0]]
        assert reference["status"][i] == want
        for k in ("peak_torque", "rms_torque", "finger_margin"):
            np.testing.assert_allclose(reference[k][i], getattr(m, k), rtol=1e-12, atol=1e-14)
        for k in ("c_min", "c_max"):  # c = T1/T2 with T1 at rounding level (1e-16 N m) here
            np.testing.assert_allclose(reference[k][i], getattr(m, k), rtol=1e-9, atol=1e-9)


def test_infeasible_chunk_is_stored_with_its_statuses(spec, reference):
    """Variants 0–47 have μ_finger = 0.02: chunk 0 is all infeasible, and kept."""
    st = reference["status"]
    assert (st[:32] == StepStatus.INFEASIBLE).all()
    assert (st[48:] == StepStatus.OK).any()
    assert reference["done"].all() and (reference["failed_steps"][:32] > 0).all()
    assert np.isfinite(reference["params"]).all()


def test_results_do_not_depend_on_chunk_size(spec, reference, folder):
    r = run_sweep(spec, folder / "c96", RunOptions(micro=32, chunk=96, progress=False))
    assert r.planned == 1
    assert _same(_read(r.path), reference)


def test_full_outputs(folder):
    spec = parse_spec((folder / "full.toml").read_text(), root=folder)
    r = run_sweep(spec, folder / "full", RunOptions(micro=32, chunk=64, progress=False))
    d = _read(r.path)
    n_steps = sweep_options(spec).n_steps
    assert d["steps_tau"].shape == (96, n_steps, 2) and d["t"].shape == (n_steps,)
    i = 70
    values = dict(zip(spec.fields, d["params"][i]))
    p = plan(
        spec.base.primitive_arrays({k: jnp.asarray(v) for k, v in values.items()}),
        sweep_options(spec),
    )
    np.testing.assert_allclose(d["steps_tau"][i], p.tau, rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(d["steps_status"][i], np.asarray(p.status))


def test_resume_rewrites_only_missing_chunks(spec, reference, folder):
    out = folder / "resume"
    r = run_sweep(spec, out, RunOptions(micro=32, chunk=32, max_chunks=1, progress=False))
    assert (r.planned, r.complete) == (1, False)
    g = zarr.open_group(r.path, mode="r+")
    assert g["status"][40] == 255  # not yet planned: the "unwritten" fill value
    r = run_sweep(spec, out, RunOptions(progress=False))  # chunk and micro from the store
    assert (r.planned, r.skipped, r.complete) == (2, 1, True)
    # a chunk written but not flagged (killed between the data and the flag) is redone
    g["done"][1] = 0
    g["peak_torque"][32:64] = -1.0
    r = run_sweep(spec, out, RunOptions(progress=False))
    assert (r.planned, r.skipped) == (1, 2)
    assert _same(_read(r.path), reference)


def test_default_chunk_fits_a_small_sweep(spec, folder):
    r = run_sweep(spec, folder / "small", RunOptions(micro=32, progress=False))
    g = zarr.open_group(r.path, mode="r")
    assert g.attrs["chunk"] == 96 and r.planned == 1  # not padded up to 4096


def test_a_store_is_only_resumed_by_its_own_sweep(spec, reference, folder):
    other = parse_spec(
        (folder / "summary.toml").read_text().replace("seed = 7", "seed = 8"), root=folder
    )
    with pytest.raises(SpecError, match="different sweep"):
        run_sweep(other, folder / "ref", RunOptions(progress=False))
    with pytest.raises(SpecError, match="resume with --chunk 32"):
        run_sweep(spec, folder / "ref", RunOptions(chunk=64, progress=False))
    with pytest.raises(SpecError, match="multiple of micro"):
        run_sweep(spec, folder / "x", RunOptions(micro=32, chunk=48, progress=False))


def test_report(spec, reference, folder):
    s = write_report(folder / "ref" / "results.zarr", folder / "ref")
    st = reference["status"]
    assert s["n_variants"] == 96 and s["feasible"] == int((st == 0).sum())
    assert s["failures"] == {"INFEASIBLE": int((st == StepStatus.INFEASIBLE).sum())}
    ok = st == 0
    pk = reference["peak_torque"][ok]
    m = s["metrics"]["peak_torque"]
    assert m["count"] == ok.sum() and m["max"] == pk.max() and m["mean"] == pytest.approx(pk.mean())
    width = (np.arcsinh(pk.max()) - np.arcsinh(pk.min())) / 4096
    for q in (5, 50, 95):  # the inverse-CDF quantile, to one bin
        want = np.quantile(pk, q / 100, method="inverted_cdf")
        assert abs(np.arcsinh(m[f"p{q:02d}"]) - np.arcsinh(want)) <= width
    mu = s["fields"]["contact.mu_finger"]
    assert mu["values"] == [0.02, 0.9] and mu["feasible_fraction"][0] == 0.0
    for name in ("summary.json", "summary.csv", "c_range.png", "feasibility.png"):
        assert (folder / "ref" / name).stat().st_size > 0
    assert summarize(folder / "ref" / "results.zarr")["complete"]


# --- several devices and processes (fresh interpreters) -----------------------------


def _env(devices: int = 1) -> dict:
    env = dict(os.environ)
    flags = re.sub(r"--xla_force_host_platform_device_count=\S*", "", env.get("XLA_FLAGS", ""))
    env["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={devices}".strip()
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _batch(spec_path: Path, out: Path, *extra: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "ihm_jax.cli",
        "batch",
        str(spec_path),
        "--out",
        str(out),
        "--micro",
        "32",
        *extra,
    ]


def test_one_two_and_four_devices_agree(reference, folder):
    code = f"""
import jax, json
jax.config.update("jax_enable_x64", True)
from pathlib import Path
from ihm_jax.sweep import RunOptions, load_spec, run_sweep
spec = load_spec({str(folder / "summary.toml")!r})
assert len(jax.local_devices()) == 4
for d, chunk in ((1, 32), (2, 64), (4, 128)):
    run_sweep(spec, Path({str(folder)!r}) / f"dev{{d}}", RunOptions(micro=32, chunk=chunk,
              devices=d, progress=False))
"""
    r = subprocess.run(
        [sys.executable, "-c", code], env=_env(4), capture_output=True, text=True, timeout=600
    )
    assert r.returncode == 0, r.stderr[-2000:]
    for d in (1, 2, 4):
        assert _same(_read(folder / f"dev{d}" / "results.zarr"), reference), d


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_split_and_merge(reference, folder):
    out = folder / "two"
    coord = f"127.0.0.1:{_free_port()}"
    procs = [
        subprocess.Popen(
            _batch(
                folder / "summary.toml",
                out,
                "--chunk",
                "32",
                "--coordinator",
                coord,
                "--num-processes",
                "2",
                "--process-id",
                str(k),
                "--quiet",
            ),
            env=_env(1),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for k in range(2)
    ]
    outs = [p.communicate(timeout=600) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1][-2000:] for o in outs]
    text = outs[0][0]  # the collectives library may print a line of its own first
    head = json.loads(text[text.index("{") :])
    assert head["complete"] and head["chunks_planned"] == 2  # chunks 0 and 2 of 3
    assert "{" not in outs[1][0]  # only process 0 reports
    assert _same(_read(out / "results.zarr"), reference)
    assert (out / "summary.json").is_file()


def _flags_done(out) -> int:
    try:
        return int(np.asarray(zarr.open_group(out / "results.zarr", mode="r")["done"][:]).sum())
    except Exception:  # the store is still being created
        return 0


def test_a_killed_run_resumes(tmp_path):
    """SIGKILL mid-run (after the first chunk is flagged), then resume: same bits."""
    _base(tmp_path)
    spec_path = tmp_path / "long.toml"
    spec_path.write_text(
        '[sweep]\nbase = "base.toml"\nsamples = 16384\nseed = 1\n[vary]\n'
        '"object.mass" = { uniform = [0.03, 0.08] }\n'
    )
    out = tmp_path / "killed"
    p = subprocess.Popen(
        _batch(spec_path, out, "--chunk", "64", "--quiet"),
        env=_env(1),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    flags = out / "results.zarr" / "done" / "c"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and p.poll() is None:
        # a flag file can be listed before its contents land: wait until one reads as done
        if flags.is_dir() and any(flags.iterdir()) and _flags_done(out) >= 1:
            break
        time.sleep(0.01)
    assert p.poll() is None, "the run ended before it could be killed"
    p.send_signal(signal.SIGKILL)
    p.wait()
    g = zarr.open_group(out / "results.zarr", mode="r")
    done = np.asarray(g["done"][:])
    assert 1 <= done.sum() < done.size
    r = subprocess.run(
        _batch(spec_path, out, "--quiet"), env=_env(1), capture_output=True, text=True, timeout=600
    )
    assert r.returncode == 0, r.stderr[-2000:]
    head = json.loads(r.stdout)
    assert head["complete"] and head["chunks_resumed"] == int(done.sum())
    fresh = tmp_path / "fresh"
    r = subprocess.run(
        _batch(spec_path, fresh, "--chunk", "1024", "--quiet"),
        env=_env(1),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert _same(_read(out / "results.zarr"), _read(fresh / "results.zarr"))
