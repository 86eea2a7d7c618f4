"""Configs are validated at the boundary; the CLI writes complete outputs or none."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from ihm_jax.cli import main
from ihm_jax.config import ConfigError, load_config, parse_config
from ihm_jax.presets import PRESETS, preset_config

ROOT = Path(__file__).resolve().parents[1]


def _cfg(name="sliding"):
    return tomllib.loads((ROOT / "configs" / "thesis" / f"{name}.toml").read_text())


@pytest.mark.parametrize("name", PRESETS)
def test_repo_configs_equal_builtin_presets(name):
    assert load_config(ROOT / "configs" / "thesis" / f"{name}.toml") == preset_config(name)


@pytest.mark.parametrize(
    "path, value, match",
    [
        (("finger", "link_lengths"), [0.08, -0.05], r"finger\.link_lengths\.1.*greater than 0"),
        (("object", "mass"), 0.0, r"object\.mass.*greater than 0"),
        (("contact", "mu_ground"), -0.1, r"contact\.mu_ground.*greater than or equal to 0"),
        (("primitive", "durations"), [0.5, -0.5, 0.5], r"primitive\.durations\.1"),
        (("primitive", "waypoints"), [0.05, 0.08], r"waypoints needs"),
        (("object", "size"), [0.05], r"size must have 2"),
        (("finger", "elbow"), "sideways", r"finger\.elbow"),
        (("finger", "colour"), "red", r"finger\.colour.*Extra inputs"),
        (("limits", "c_range"), [2.0, 1.0], r"c_min ≤ c_max"),
        (("object", "position"), [0.07, 0.015], r"object\.position\[0\] .* must equal"),
        (("contact", "position"), [0.0, 0.05], r"contact\.position .* not on the object's surface"),
        (("contact", "position"), [0.0, 0.0], r"not on the object's surface"),  # the COM
        (("contact", "position"), [0.03, 0.015], r"not on the object's surface"),  # beyond
    ],
)
def test_bad_values_name_the_field(path, value, match):
    data = _cfg()
    data.setdefault(path[0], {})[path[1]] = value
    with pytest.raises(ConfigError, match=match):
        parse_config(data)


def test_cli_plan_writes_outputs(tmp_path):
    out = tmp_path / "tip"
    assert main(["plan", "--preset", "tipping", "--out", str(out)]) == 0
    d = np.load(out / "plan.npz")
    n = d["t"].shape[0]
    for key, shape in [
        ("tau", (n, 2)),
        ("c", (n,)),
        ("F14", (n, 2)),
        ("F12", (n, 2)),
        ("F23", (n, 2)),
        ("F34", (n, 2)),
        ("q", (n, 2)),
        ("qd", (n, 2)),
        ("qdd", (n, 2)),
        ("object_pose", (n, 3)),
        ("status", (n,)),
    ]:
        assert d[key].shape == shape, key
    s = json.loads((out / "summary.json").read_text())
    assert s["feasible"] and s["friction_ok"] and s["steps"] == n
    assert s["max_newton_euler_residual"] <= 1e-9
    assert {"mechanism.png", "torques.png", "transmission.png"} <= set(s["figures"])
    assert all((out / f).stat().st_size > 1000 for f in s["figures"])
    assert s["link_clearance"] == {
        "ok": True,
        "steps_link_in_object": 0,
        "steps_below_ground": 0,
        "first_at_s": None,
    }


def test_the_plan_workflow_is_a_library_call_the_cli_only_wraps(tmp_path):
    """``report.plan_report`` + ``write_plan_report`` (no command line): the plan equals
    ``planner.plan`` of the config, and the files equal what ``ihm-jax plan`` writes."""
    from ihm_jax.io import jsonable
    from ihm_jax.planner import plan
    from ihm_jax.presets import preset_config
    from ihm_jax.report import PLAN_ARRAYS, plan_report, write_plan_report

    cfg = preset_config("rolling")
    r = plan_report(cfg, label="preset:rolling")
    ref = plan(cfg.primitive_arrays(), cfg.options())
    np.testing.assert_array_equal(np.asarray(r.plan.tau), np.asarray(ref.tau))
    assert r.summary["feasible"] and r.summary["steps"] == ref.t.shape[0]
    assert not (tmp_path / "lib").exists()  # computing writes nothing
    lib = write_plan_report(r, tmp_path / "lib", figures=False)
    argv = ["plan", "--preset", "rolling", "--no-figures", "--out", str(tmp_path / "cli")]
    assert main(argv) == 0
    a, b = np.load(tmp_path / "lib" / "plan.npz"), np.load(tmp_path / "cli" / "plan.npz")
    assert sorted(a.files) == sorted(PLAN_ARRAYS) == sorted(b.files)
    for k in PLAN_ARRAYS:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    cli = json.loads((tmp_path / "cli" / "summary.json").read_text())
    for s in (lib, cli):
        s.pop("plan_seconds_including_compile")
    assert jsonable(lib) == cli  # as write_json writes it


def test_cli_plan_warns_when_a_link_is_below_the_ground(tmp_path, capsys):
    """Elbow down, the sliding finger's middle joint is below the ground line (the base
    sits on it): the LP does not see that, the plan says so."""
    text = (ROOT / "configs/thesis/sliding.toml").read_text()
    assert 'elbow = "up"' in text
    cfg = tmp_path / "down.toml"
    cfg.write_text(text.replace('elbow = "up"', 'elbow = "down"'))
    out = tmp_path / "down"
    assert main(["plan", str(cfg), "--out", str(out), "--no-figures"]) == 0
    s = json.loads((out / "summary.json").read_text())
    d = np.load(out / "plan.npz")
    j2y = 0.08 * np.sin(d["q"][:, 0])  # the middle joint's height
    assert load_config(cfg).finger.link_lengths[0] == 0.08
    assert (j2y < -1e-3).all()
    lc = s["link_clearance"]
    assert not lc["ok"] and lc["first_at_s"] == 0.0
    # the middle joint is below the ground, and the second link comes up through the
    # box to reach its top face
    assert lc["steps_below_ground"] == s["steps"] == lc["steps_link_in_object"]
    err = capsys.readouterr().err
    assert f"{s['steps']} step(s) with the finger below the ground line" in err
    assert f"{s['steps']} step(s) with a link through the object" in err


def test_cli_plan_checks_a_disk_s_clearance(tmp_path):
    """The rolling preset's links clear its disk; centred on the first link's middle,
    the disk is cut by it."""
    out = tmp_path / "roll"
    assert main(["plan", "--preset", "rolling", "--out", str(out), "--no-figures"]) == 0
    assert json.loads((out / "summary.json").read_text())["link_clearance"]["ok"]
    d = np.load(out / "plan.npz")
    from ihm_jax.dynamics.clearance import link_clearance

    cfg = preset_config("rolling")
    r = cfg.object.size[0]
    l1 = cfg.finger.link_lengths[0]
    mid = 0.5 * l1 * np.stack([np.cos(d["q"][:, 0]), np.sin(d["q"][:, 0])], -1)
    moved = np.column_stack([mid, d["object_pose"][:, 2]])
    lc = link_clearance(d["q"], moved, cfg.finger.link_lengths, (r,), -1.0, shape="disk")
    assert lc.in_object.all() and not lc.below_ground.any()


def test_cli_bad_config_exits_nonzero_and_writes_nothing(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[finger]\nlink_lengths = [0.08, -0.05]\n")
    out = tmp_path / "out"
    assert main(["plan", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "finger.link_lengths" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_contact_on_any_face_or_the_rim_is_accepted():
    for pos in ([0.0, 0.015], [0.025, 0.0], [-0.01, -0.015], [0.025, 0.015]):  # faces, corner
        data = _cfg()
        data["contact"]["position"] = pos
        parse_config(data)
    data = _cfg("rolling")
    r = data["object"]["size"][0]
    data["contact"]["position"] = [r * 0.6, r * 0.8]
    parse_config(data)
    data["contact"]["position"] = [r * 0.6, r * 0.7]
    with pytest.raises(ConfigError, match="rim"):
        parse_config(data)


def test_cli_checks_out_before_the_work_and_numbers_at_parse(tmp_path, capsys):
    f = tmp_path / "file.txt"
    f.write_text("x")
    assert main(["plan", "--preset", "sliding", "--out", str(f / "sub")]) == 2
    assert "exists and is not a folder" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["lp-demo", "--batch", "0"])
    assert "must be ≥ 1" in capsys.readouterr().err


def test_cli_unreachable_geometry_exits_nonzero_and_writes_nothing(tmp_path, capsys):
    text = (ROOT / "configs" / "thesis" / "sliding.toml").read_text()
    text = text.replace("position = [0.05, 0.015]", "position = [0.25, 0.015]").replace(
        "waypoints = [0.05, 0.08, 0.05, 0.08]", "waypoints = [0.25, 0.28, 0.25, 0.28]"
    )
    far = tmp_path / "far.toml"
    far.write_text(text)
    out = tmp_path / "out"
    assert main(["plan", str(far), "--out", str(out), "--no-figures"]) == 2
    assert "workspace" in capsys.readouterr().err
    assert not out.exists()


def test_field_units_follow_the_config_paths():
    from ihm_jax.config import field_unit

    assert field_unit("object.mass", "sliding") == "kg"
    assert field_unit("finger.link_lengths[1]", "sliding") == "m"
    assert field_unit("primitive.durations[0]", "rolling") == "s"
    assert field_unit("primitive.waypoints[1]", "sliding") == "m"
    assert field_unit("primitive.waypoints[1]", "tipping") == "rad"
    assert field_unit("contact.mu_finger", "sliding") == ""


def test_robust_section_and_the_margin_objective_are_checked(tmp_path, capsys):
    data = _cfg("rolling")
    data["robust"] = {"friction_safety": [1.5, 1.2], "normal_floor": 0.2}
    cfg = parse_config(data)
    assert cfg.robust.friction_safety == (1.5, 1.2)
    data["solver"] = {"objective": "margin"}  # no torque or force limit
    with pytest.raises(ConfigError, match=r"margin.*limits\.torque_limit"):
        parse_config(data)
    data["limits"] = {"torque_limit": [0.3, 0.3]}
    assert parse_config(data).options().objective == "margin"
    sliding = _cfg()
    sliding["robust"] = {"friction_safety": [1.0, 1.3]}
    with pytest.raises(ConfigError, match="kinetic"):
        parse_config(sliding)
    # The CLI's --objective margin meets the same check before any work.
    out = tmp_path / "out"
    assert main(["plan", "--preset", "rolling", "--objective", "margin", "--out", str(out)]) == 2
    assert "limits.torque_limit" in capsys.readouterr().err
    assert not out.exists()
