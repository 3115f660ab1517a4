"""Any mesh through the object-loading path: accepted / refused / crashed, and the SDF grid's seconds, old vs new.

    .venv/bin/python benchmarks/bench_meshes.py [--grid-dim 64] [--old-points 2000] [--repeats 1] [--backends]

Suite: trimesh ships no test models in its wheel, so the meshes are built here from ``trimesh.creation`` and
written to files of every format the loader reads (``.obj .ply .stl .off .glb``): boxes, icospheres up to 328k
faces, a capsule, a cylinder, a 102k-face torus, a subdivided 197k-face box, open meshes, non-manifold ones, a
thin CAD-like plate of 1000 x 600 x 3 mm made of long thin triangles, a triangle soup, and the broken kinds (empty
file, point cloud, zero-area faces, NaN vertices, one face). Each is loaded with
:func:`mamihoi.pipeline.objects.load_object`: **accepted**, **refused** (a ``ValueError`` / ``FileNotFoundError``
/ ``TypeError`` of one line: shown) or **crashed** (anything else, or an error of several lines).

SDF seconds per accepted mesh, the two ways interleaved (random order per round, ``--repeats`` rounds):

* **new**: :func:`mamihoi.data.sdf_grid.compute_sdf_grid` at ``--grid-dim`` (libigl, coarse to fine with certified
  bounds), the whole grid;
* **old** (the baseline, kept only here): what this library did before, ``-trimesh.proximity.signed_distance`` of
  the grid points, timed on ``--old-points`` random grid points and scaled to the grid (``old s (est.)``: its
  cost is per point); a ``MemoryError`` there is the crash the old way had.

``max err / voxel`` compares the new grid (trilinear queries) with the exact signed distance
(:func:`mamihoi.data.sdf_grid.mesh_signed_distance`) at those points. ``--backends`` adds the two libraries that
were measured to choose one, each on every grid point with no shortcut, with their largest error at those points:
libigl's ``signed_distance`` (fast winding number sign; it scales distances by ``1 - 2|w|``, so near holes they
shrink) and Open3D's ``RaycastingScene.compute_signed_distance`` (sign by ray parity; float32; when ``open3d`` is
installed, which it is not as a dependency). Writes a run record (``_results.Record``) with the CPU seconds of the process too: on a shared
machine, wall time grows with the load, CPU time much less.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
import warnings
from pathlib import Path
from typing import Callable

import numpy as np
import torch
import trimesh

from _common import goal, interleaved
from _results import Record

from mamihoi.data.sdf_grid import compute_sdf_grid, grid_points, mesh_signed_distance
from mamihoi.pipeline.objects import load_object


def _subdivided(mesh: trimesh.Trimesh, faces: int) -> trimesh.Trimesh:
    while len(mesh.faces) < faces:
        mesh = mesh.subdivide()
    return mesh


def _cad_plate() -> trimesh.Trimesh:
    """A closed 1000 x 600 x 3 mm plate whose top and bottom are strips of triangles 600 mm long, 0.5 mm wide."""
    xs = np.linspace(0.0, 1000.0, 2001)
    corners = ((0.0, 0.0), (600.0, 0.0), (600.0, 3.0), (0.0, 3.0))  # (y, z) around the cross-section
    vertices = np.concatenate([np.stack([xs, np.full_like(xs, y), np.full_like(xs, z)], 1) for y, z in corners])
    n, k = len(xs), np.arange(len(xs) - 1)
    faces = []
    for side in range(4):  # the four long sides, each a strip of quads split in two
        a, b = side * n + k, ((side + 1) % 4) * n + k
        faces += [np.stack([a, a + 1, b + 1], 1), np.stack([a, b + 1, b], 1)]
    for end in (0, n - 1):  # the two 600 x 3 mm ends
        faces.append(np.array([[end, n + end, 2 * n + end], [end, 2 * n + end, 3 * n + end]]))
    mesh = trimesh.Trimesh(vertices, np.concatenate(faces), process=False)
    mesh.fix_normals()
    return mesh


def _soup(count: int = 2000, seed: int = 0) -> trimesh.Trimesh:
    """``count`` disconnected random triangles (sides about 5 cm) in a 60 cm cube."""
    rng = np.random.default_rng(seed)
    centres = rng.uniform(0.0, 0.6, (count, 1, 3))
    vertices = (centres + rng.normal(0.0, 0.03, (count, 3, 3))).reshape(-1, 3)
    return trimesh.Trimesh(vertices, np.arange(3 * count).reshape(-1, 3), process=False)


def suite() -> dict[str, tuple[str, Callable[[Path], None]]]:
    """name -> (file suffix, writer of that file)."""
    def mesh(build: Callable[[], trimesh.Trimesh]) -> Callable[[Path], None]:
        return lambda path: build().export(path)

    def text(content: str) -> Callable[[Path], None]:
        return lambda path: path.write_text(content)

    box = trimesh.creation.box(extents=(0.6, 0.45, 0.55))
    edge_pair = trimesh.creation.box(extents=(0.3, 0.3, 0.3))
    edge_pair.apply_translation((0.3, 0.0, 0.3))
    return {
        "box 12 faces": (".obj", mesh(lambda: box)),
        "box subdivided 197k faces": (".ply", mesh(lambda: _subdivided(box, 100_000))),
        "icosphere 1k faces": (".stl", mesh(lambda: trimesh.creation.icosphere(3, radius=0.3))),
        "icosphere 82k faces": (".ply", mesh(lambda: trimesh.creation.icosphere(6, radius=0.3))),
        "icosphere 328k faces": (".ply", mesh(lambda: trimesh.creation.icosphere(7, radius=0.3))),
        "capsule 8k faces": (".off", mesh(lambda: trimesh.creation.capsule(0.6, 0.15, count=[64, 64]))),
        "cylinder 256 faces": (".obj", mesh(lambda: trimesh.creation.cylinder(0.2, 0.9, sections=64))),
        "torus 102k faces": (".ply", mesh(lambda: trimesh.creation.torus(0.4, 0.1, major_sections=400,
                                                                        minor_sections=128))),
        "chair-like glTF 3.3 units": (".glb", mesh(lambda: trimesh.creation.box(extents=(1.5, 3.3, 1.4)))),
        "open box (2 faces missing)": (".obj", mesh(lambda: trimesh.Trimesh(box.vertices, box.faces[:-2],
                                                                          process=False))),
        "open cylinder (no caps)": (".ply", mesh(lambda: trimesh.creation.annulus(0.19, 0.2, 0.9, sections=64)
                                                  .submesh([np.arange(128, 256)], append=True))),
        "non-manifold (boxes sharing an edge)": (".obj", mesh(lambda: trimesh.util.concatenate(
            [trimesh.creation.box(extents=(0.3, 0.3, 0.3)), edge_pair]))),
        "non-manifold fins": (".obj", text("v 0 0 0\nv .3 0 0\nv 0 .3 0\nv 0 0 .3\nv 0 -.3 0\n"
                                           "f 1 2 3\nf 1 2 4\nf 1 2 5\n")),
        "CAD plate 1000 mm, long thin triangles": (".stl", mesh(_cad_plate)),
        "triangle soup 2k": (".ply", mesh(_soup)),
        "one face": (".obj", text("v 0 0 0\nv .5 0 0\nv 0 .4 0\nf 1 2 3\n")),
        "empty file": (".obj", text("")),
        "point cloud": (".ply", text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                                     "property float z\nend_header\n0 0 0\n1 0 0\n0 1 0\n")),
        "zero-area faces only": (".obj", text("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\nf 3 2 1\n")),
        "NaN vertex": (".obj", text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")),
    }


def load(path: Path) -> tuple[str, object, str, list[str]]:
    """``(status, object or None, one-line message, warnings)`` of loading ``path``."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            obj = load_object(path)
        except (ValueError, FileNotFoundError, TypeError) as error:
            message = str(error)
            return ("refused" if "\n" not in message else "crashed"), None, message, []
        except Exception as error:  # noqa: BLE001 - what the benchmark counts
            return "crashed", None, f"{type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}", []
    return "accepted", obj, "", [str(w.message) for w in caught]


def _backends(mesh: trimesh.Trimesh, points: np.ndarray, out: dict[str, np.ndarray]) -> dict[str, Callable]:
    """The two libraries, every point queried (``--backends``); each call leaves its values in ``out``."""
    import igl

    vertices, faces = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)

    def libigl_sdf() -> None:
        out["libigl signed_distance"] = igl.signed_distance(
            points, vertices, faces, sign_type=igl.SIGNED_DISTANCE_TYPE_FAST_WINDING_NUMBER)[0]

    calls: dict[str, Callable] = {"libigl signed_distance": libigl_sdf}
    try:
        import open3d as o3d
    except ImportError:
        return calls

    def open3d_sdf() -> None:
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32)))
        out["open3d compute_signed_distance"] = scene.compute_signed_distance(
            o3d.core.Tensor(points.astype(np.float32))).numpy().astype(np.float64)

    calls["open3d compute_signed_distance"] = open3d_sdf
    return calls


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--grid-dim", type=int, default=64)
    parser.add_argument("--old-points", type=int, default=20000,
                        help="grid points the old way is timed on (20000: one chunk of its loop)")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--backends", action="store_true", help="also time libigl and Open3D on every grid point")
    parser.add_argument("--only", nargs="*", default=None, help="names (substrings) of the meshes to run")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    record = Record("meshes")
    work = Path(tempfile.mkdtemp(prefix="mamihoi_bench_meshes_"))
    rows, backend_rows, measurements = [], [], {}
    g = args.grid_dim
    try:
        for name, (suffix, write) in suite().items():
            if args.only and not any(part in name for part in args.only):
                continue
            path = work / f"{name.split()[0]}{len(rows)}{suffix}"
            write(path)
            status, obj, message, notes = load(path)
            row = {"mesh": name, "file": suffix, "faces": "", "status": status, "message": message,
                   "unit": "", "new s": "", "new CPU s": "", "old s (est.)": "", "speedup": "",
                   "max err / voxel": ""}
            measurements[name] = {"status": status, "message": message, "warnings": notes}
            if obj is None:
                rows.append(row)
                print(f"{name}: {status}: {message}", flush=True)
                continue
            mesh = obj.mesh
            row["faces"], row["unit"] = len(mesh.faces), f"{obj.unit} (x{obj.scale:g})"
            probe = compute_sdf_grid(mesh, 2, padding=0.1)  # the grid's bounds, cheaply
            every = grid_points(probe.bounds_min.double(), probe.bounds_max.double(), g).reshape(-1, 3).numpy()
            pick = np.random.default_rng(args.seed).choice(len(every), min(args.old_points, len(every)), replace=False)
            sample = every[pick]
            out: dict[str, object] = {}

            def new() -> float:
                start = time.process_time()
                out["grid"] = compute_sdf_grid(mesh, g)
                return time.process_time() - start

            def old() -> object:
                try:
                    return -trimesh.proximity.signed_distance(mesh, sample)
                except MemoryError as error:
                    out["old_error"] = f"MemoryError: {str(error).splitlines()[0]}"
                    return None

            cpu: list[float] = []
            samples = interleaved({"new": lambda: cpu.append(new()), "old": old}, repeats=args.repeats, warmup=0,
                                  seed=args.seed)
            new_s, old_s = float(np.median(samples["new"])), float(np.median(samples["old"])) * len(every) / len(sample)
            grid = out["grid"]
            exact = mesh_signed_distance(mesh, sample)
            got = grid.query(torch.from_numpy(sample).float()).double().numpy()
            error = float(np.abs(got - exact).max() / float(grid.voxel_size.max()))
            row.update({"new s": round(new_s, 2), "new CPU s": round(float(np.median(cpu)), 2),
                        "max err / voxel": round(error, 3)})
            if "old_error" in out:
                row["old s (est.)"] = f"crashed: {out['old_error'][:70]}"
            else:
                row["old s (est.)"], row["speedup"] = round(old_s, 1), round(old_s / new_s, 1)
            measurements[name].update({"faces": len(mesh.faces), "new_s": samples["new"], "new_cpu_s": cpu,
                                       "old_s_sample": samples["old"], "old_points": len(sample),
                                       "old_error": out.get("old_error"), "max_err_voxels": error})
            if args.backends:
                values: dict[str, np.ndarray] = {}
                timed = interleaved(_backends(mesh, every, values), repeats=args.repeats, warmup=0, seed=args.seed)
                voxel = float(grid.voxel_size.max())
                errors = {k: float(np.abs(v[pick] - exact).max() / voxel) for k, v in values.items()}
                backend_rows.append({"mesh": name, "faces": len(mesh.faces), "compute_sdf_grid s": round(new_s, 2),
                                     "max err / voxel": round(error, 3),
                                     **{k: f"{np.median(timed[k]):.2f} s, {errors[k]:.3g}" for k in timed}})
                measurements[name].update({"backends_s": timed, "backends_max_err_voxels": errors})
            rows.append(row)
            print(f"{name}: {row}", flush=True)
        counts = {s: sum(r["status"] == s for r in rows) for s in ("accepted", "refused", "crashed")}
        record.table(f"{len(rows)} meshes through load_object, SDF {g}^3 (new: the whole grid; old: "
                     f"{args.old_points} points, scaled to the grid); {counts['accepted']} accepted, "
                     f"{counts['refused']} refused, {counts['crashed']} crashed", rows,
                     ["mesh", "file", "faces", "status", "unit", "new s", "new CPU s", "old s (est.)", "speedup",
                      "max err / voxel", "message"])
        if backend_rows:
            record.table(f"The libraries on every one of the {g}^3 grid points, no shortcut: seconds, and the largest "
                         f"error at the {args.old_points} points in voxels (exact: distance to the nearest face, "
                         "negative where the winding number exceeds 1/2)", backend_rows, list(backend_rows[0]))
        big = [r for r in rows if r["status"] == "accepted" and isinstance(r["faces"], int)
               and 80_000 <= r["faces"] <= 210_000]
        if big and g == 64:
            record.goals["64^3 SDF of a ~100k-face mesh, slowest of them"] = goal(
                max(r["new s"] for r in big), "<=", 3.0, ", ".join(f"{r['mesh']}: {r['new s']} s" for r in big))
        record.note(f"os.cpu_count() = {os.cpu_count()}; wall times grow with the load average recorded here")
        record.measurements = {"config": vars(args), "meshes": measurements}
        record.write()
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
