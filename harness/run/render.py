"""Particle snapshots (VTK, via meshio) and `emps render`.

`emps run CASE --impl NAME --snapshots every=N` writes one VTK UnstructuredGrid
file of vertex cells per snapshot (point data: velocity, speed, pressure, type)
and a ParaView collection `run.pvd` under reports/snapshots/<case>__<impl>__<time>/
(git-ignored; bulky per-particle data never goes into git).

    emps render RUN_DIR [--gif] [--every K] [--color pressure|speed|type]

draws each snapshot as a side view (x against the vertical axis; 3D runs are
projected along y), as a PNG sequence under RUN_DIR/png/ and optionally a GIF.
"""

from __future__ import annotations

import datetime as _dt
import io
import json
import os
import re
from pathlib import Path

import numpy as np

from emps_bench.harness.core.errors import BadInput
from emps_bench.harness.core.paths import ensure_dir, read_text_bounded, write_output

TYPE_LABEL = {0: "fluid", 1: "wall", -1: "ghost"}


def parse_snapshots(text: str) -> int:
    m = re.fullmatch(r"\s*(?:every\s*=\s*)?(\d+)\s*", text or "")
    if not m or int(m.group(1)) < 1:
        raise BadInput(f"--snapshots: expected every=N with N >= 1, got '{text}'")
    return int(m.group(1))


def snapshot_run_dir(case: str, impl: str, root: Path | None = None) -> Path:
    from emps_bench.harness.core.paths import ensure_dir, safe_name
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%S%fZ")
    safe_name("case.name", case)
    safe_name("--impl", impl)
    if root is None:
        return ensure_dir("reports", "snapshots", f"{case}__{impl}__{stamp}")
    return ensure_dir(root, f"{case}__{impl}__{stamp}")


def write_snapshot(run_dir: str | Path, step: int, t: float, state, dim: int) -> Path:
    import meshio
    from emps_bench.harness.core.paths import ensure_dir, open_lock
    run_dir = ensure_dir(run_dir)
    n = len(state.types)
    pts = np.zeros((n, 3))
    vel = np.zeros((n, 3))
    if dim == 2:  # (x, z) -> (x, 0, z): the vertical axis stays z in ParaView
        pts[:, 0], pts[:, 2] = state.pos[:, 0], state.pos[:, 1]
        vel[:, 0], vel[:, 2] = state.vel[:, 0], state.vel[:, 1]
    else:
        pts[:, :] = state.pos
        vel[:, :] = state.vel
    mesh = meshio.Mesh(pts, [("vertex", np.arange(n, dtype=np.int64).reshape(-1, 1))],
                       point_data={"velocity": vel, "speed": np.linalg.norm(vel, axis=1),
                                   "pressure": np.asarray(state.prs, float),
                                   "type": np.asarray(state.types, np.int32)})
    path = run_dir / f"step_{step:07d}.vtu"
    meshio.write(str(path), mesh, binary=True)
    with os.fdopen(open_lock(run_dir / "times.jsonl"), "a") as f:
        f.write(json.dumps({"step": step, "t": t, "file": path.name}) + "\n")
    return path


def _frames(run_dir: Path) -> list[dict]:
    tfile = run_dir / "times.jsonl"
    if os.path.lexists(tfile):
        seen = {}
        for n, line in enumerate(read_text_bounded(tfile, "snapshot times", 64 * 2**20).splitlines(), 1):
            if line.strip():
                try:
                    d = json.loads(line)
                    ok = isinstance(d, dict) and isinstance(d.get("step"), int) \
                        and isinstance(d.get("file"), str) and re.fullmatch(r"step_[0-9]{1,12}\.vtu", d["file"])
                except (json.JSONDecodeError, RecursionError):
                    ok = False
                if not ok:
                    raise BadInput(f"emps render: {tfile}:{n}: not a snapshot line "
                                   '({"step": N, "t": T, "file": "step_N.vtu"})')
                seen[d["step"]] = d
        return [seen[k] for k in sorted(seen)]
    return [{"step": int(p.stem.split("_")[-1]), "t": None, "file": p.name}
            for p in sorted(run_dir.glob("step_*.vtu"))]


def finish_snapshots(run_dir: str | Path, record: dict) -> Path:
    """run.pvd (ParaView time series) and meta.json (the record's id, case, impl)."""
    run_dir = Path(run_dir)
    frames = _frames(run_dir)
    items = "\n".join(f'    <DataSet timestep="{f["t"]}" part="0" file="{f["file"]}"/>' for f in frames)
    write_output(run_dir / "run.pvd",
        '<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n  <Collection>\n'
        f"{items}\n  </Collection>\n</VTKFile>\n")
    meta = {"record_id": record.get("id"), "case": record.get("case", {}).get("name"),
            "impl": record.get("impl", {}).get("name"), "dim": record.get("case", {}).get("dim"),
            "spacing": record.get("case", {}).get("spacing"), "snapshots": len(frames)}
    write_output(run_dir / "meta.json", json.dumps(meta, indent=1) + "\n")
    return run_dir


def render(run_dir: str | Path, every: int = 1, color: str = "pressure", gif: bool = False,
           dpi: int = 80, fps: int = 10) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import meshio
    run_dir = Path(run_dir)
    frames = _frames(run_dir)[::max(1, every)]
    if not frames:
        raise BadInput(f"emps render: no snapshots (step_*.vtu) in {run_dir}")
    meta = {}
    if os.path.lexists(run_dir / "meta.json"):
        from emps_bench.harness.core.paths import InputError, read_bounded
        try:
            meta = json.loads(read_bounded(run_dir / "meta.json", "snapshot meta", 1 * 2**20))
        except (InputError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
            raise BadInput(f"emps render: {run_dir / 'meta.json'}: {str(exc)[:200]}; allowed: "
                           "the meta.json `emps run --snapshots` wrote") from None
        if not isinstance(meta, dict):
            raise BadInput(f"emps render: {run_dir / 'meta.json'}: not a JSON object")
    meshes = [meshio.read(str(run_dir / f["file"])) for f in frames]
    allp = np.concatenate([m.points for m in meshes])
    x0, x1 = allp[:, 0].min(), allp[:, 0].max()
    z0, z1 = allp[:, 2].min(), allp[:, 2].max()
    if color == "pressure":
        vmax = max(float(np.max(m.point_data["pressure"])) for m in meshes) or 1.0
    elif color == "speed":
        vmax = max(float(np.max(m.point_data["speed"][m.point_data["type"] == 0], initial=0))
                   for m in meshes) or 1.0
    else:
        vmax = 1.0
    out_dir = ensure_dir(run_dir, "png")
    pngs = []
    for f, m in zip(frames, meshes):
        typ = m.point_data["type"].ravel()
        fig, ax = plt.subplots(figsize=(7, 7 * (z1 - z0) / max(x1 - x0, 1e-9) * 0.9 + 0.8))
        l0 = float(meta.get("spacing") or (x1 - x0) / 100)
        size = max(0.5, (0.8 * 5.5 * 72 * l0 / max(x1 - x0, 1e-9)) ** 2)  # ~ one spacing wide
        w = typ == 1
        ax.scatter(m.points[w, 0], m.points[w, 2], s=size, c="0.75", lw=0)
        fl = typ == 0
        if color == "type":
            ax.scatter(m.points[fl, 0], m.points[fl, 2], s=size, c="tab:blue", lw=0)
        else:
            sc = ax.scatter(m.points[fl, 0], m.points[fl, 2], s=size, c=m.point_data[color][fl], lw=0,
                            cmap="viridis", vmin=0, vmax=vmax)
            fig.colorbar(sc, ax=ax, label="pressure [Pa]" if color == "pressure" else "|u| [m/s]",
                         shrink=0.8)
        ax.set_xlim(x0, x1)
        ax.set_ylim(z0, z1)
        ax.set_aspect("equal")
        t = f.get("t")
        ax.set_title(f"{meta.get('case', '')} {meta.get('impl', '')}  step {f['step']}"
                     + (f"  t = {t:.3f} s" if t is not None else ""), fontsize=9)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("z [m]")
        p = out_dir / f"frame_{f['step']:07d}.png"
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=dpi)
        plt.close(fig)
        write_output(p, buf.getvalue(), root=run_dir)
        pngs.append(p)
    if gif:
        from PIL import Image
        ims = [Image.open(p).convert("P", palette=Image.ADAPTIVE) for p in pngs]
        buf = io.BytesIO()
        ims[0].save(buf, format="GIF", save_all=True, append_images=ims[1:],
                    duration=int(1000 / fps), loop=0)
        g = write_output(run_dir / "run.gif", buf.getvalue(), root=run_dir)
        pngs.append(g)
    return pngs


def cmd_render(args) -> int:
    files = render(args.run_dir, every=args.every, color=args.color, gif=args.gif)
    print(f"emps render: {len(files)} files in {Path(args.run_dir)}")
    for f in files[-3:]:
        print(f"  {f}")
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("render", help="PNG sequence / GIF from a run's VTK snapshots")
    p.add_argument("run_dir", help="a folder written by `emps run ... --snapshots every=N`")
    p.add_argument("--every", type=int, default=1, help="use every K-th snapshot")
    p.add_argument("--color", choices=["pressure", "speed", "type"], default="pressure")
    p.add_argument("--gif", action="store_true", help="also write run.gif")
    p.set_defaults(func=cmd_render)
