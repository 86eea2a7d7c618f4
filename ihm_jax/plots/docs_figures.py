"""Rebuild ``docs/figures/`` and the numbers quoted in ``docs/thesis.md``.

Usage (from the repository root)::

    python -c "from ihm_jax.plots.docs_figures import write_docs_figures; \
write_docs_figures('docs/figures')"

For each preset it plans the thesis primitive, writes the full figure set with
:func:`ihm_jax.plots.plan_figures` into a temporary folder, and copies the figures into
``dest/<preset>/`` as 256-colour PNGs (the docs stay small); the GIFs are copied as they
are. It also plans the variants the docs compare (finite-difference derivatives, the IPM
solver, the contact-frame cone, the edges ground model) and writes every number the docs
quote to ``dest/numbers.json``.
"""

from __future__ import annotations

import dataclasses
import io
import json
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ..io import write_bytes
from ..status import StepStatus

PRESETS = ("sliding", "rolling", "tipping")


def _arrays(p) -> dict[str, np.ndarray]:
    return {k: np.asarray(v) for k, v in p.steps().items()}


def _summary(d: dict) -> dict:
    from ..planner import StepStatus

    ok = d["status"] == StepStatus.OK
    cd = d["c"][d["c_defined"] & ok]
    return {
        "steps": int(ok.size),
        "status_counts": {s.name: int((d["status"] == s).sum()) for s in StepStatus},
        "T1_range": [float(d["tau"][:, 0].min()), float(d["tau"][:, 0].max())],
        "T2_range": [float(d["tau"][:, 1].min()), float(d["tau"][:, 1].max())],
        "max_abs_T1": float(np.abs(d["tau"][:, 0]).max()),
        "objective_max": float(d["objective"][ok].max()) if ok.any() else None,
        "c_range": [float(cd.min()), float(cd.max())] if cd.size else None,
        "c_undefined_steps": int((~d["c_defined"]).sum()),
        "finger_margin_min": float(d["finger_margin"][ok].min()) if ok.any() else None,
        "ground_margin_min": float(d["ground_margin"][ok].min()) if ok.any() else None,
        "F23y_min": float(d["F23"][:, 1].min()),
        "F34y_min": float(d["F34"][:, 1].min()),
        "F34x_range": [float(d["F34"][:, 0].min()), float(d["F34"][:, 0].max())],
        "ground_normals_min": [float(v) for v in d["ground_normals"].min(axis=0)],
        "max_newton_euler_residual": float(d["ne_residual"].max()),
    }


def _max_dtau(a: dict, b: dict) -> float:
    ok = (a["status"] == StepStatus.OK) & (b["status"] == StepStatus.OK)
    return float(np.abs(a["tau"] - b["tau"])[ok].max()) if ok.any() else float("nan")


def _quantised_png(src: Path) -> bytes:
    from PIL import Image

    with Image.open(src) as im:
        q = im.convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT)
        buf = io.BytesIO()
        q.save(buf, format="PNG", optimize=True)
    return buf.getvalue()


def write_docs_figures(dest: str | Path = "docs/figures") -> dict:
    """Plan, draw, copy; returns the numbers also written to ``dest/numbers.json``."""
    import jax

    jax.config.update("jax_enable_x64", True)
    from ..planner import plan
    from ..presets import preset
    from ._plan import plan_figures

    dest = Path(dest)
    numbers: dict = {}
    variants: dict[str, dict[str, Any]] = {
        "finite_difference": dict(derivatives="finite_difference"),
        "ipm": dict(solver="ipm"),
        "contact_cone": dict(cone="contact"),
    }
    with tempfile.TemporaryDirectory() as tmp:
        for name in PRESETS:
            prim, opts = preset(name)
            p = plan(prim, opts)
            base = _arrays(p)
            entry = {"options": dataclasses.asdict(opts), "base": _summary(base)}
            out = Path(tmp) / name
            for f in plan_figures(p, out):
                target = dest / name / f.name
                if f.suffix == ".png":
                    write_bytes(target, _quantised_png(f))
                else:
                    target.parent.mkdir(parents=True, exist_ok=True)
                    shutil.copyfile(f, target)
            for vname, kw in variants.items():
                v = _arrays(plan(prim, dataclasses.replace(opts, **kw)))
                entry[vname] = _summary(v) | {"max_abs_dtau_vs_base": _max_dtau(v, base)}
            if name == "sliding":
                eo = dataclasses.replace(opts, ground_model="edges")
                pe = plan(prim, eo)
                e = _arrays(pe)
                entry["edges"] = _summary(e) | {"max_abs_dtau_vs_base": _max_dtau(e, base)}
                for f in plan_figures(pe, Path(tmp) / "edges", animate=False):
                    if f.name in ("contact_forces.png", "friction.png"):
                        write_bytes(dest / "sliding_edges" / f.name, _quantised_png(f))
            numbers[name] = entry
    write_bytes(dest / "numbers.json", (json.dumps(numbers, indent=2) + "\n").encode())
    return numbers
