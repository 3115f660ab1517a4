"""What the viewer shows, as plain arrays: :class:`ViewerResult` (a sample, its ground truth when there is one,
waypoints and the object mesh), loaded from our ``.npz`` export (:mod:`mamihoi.viz.export`), a folder of them or
an :class:`~mamihoi.format.batch.HOIMotion`. World frame, metres, z up.

The object mesh comes from, in this order: the ``mesh`` argument (a mesh file or ``(vertices, faces)`` in the
object's rest frame, as in the dataset), the ``{stem}_object.ply`` rest mesh that ``HOIResult.save`` (``mamihoi
generate``) writes beside the ``.npz``, the ``{stem}_ply/`` folder the prediction writer puts there (its first
posed frame mapped back to the rest frame), or ``{data_root}/captured_objects/`` by the object's name. Without
one the object is drawn as an axes frame at its centre.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mamihoi.body.skeleton import NUM_JOINTS

__all__ = ["ViewerMotion", "ViewerResult", "load_result", "result_from_arrays", "result_from_motion",
           "list_results", "describe_result"]


@dataclass
class ViewerMotion:
    """One motion, world frame.

    Attributes:
        joints: ``[T, 24, 3]`` metres. obj_com: ``[T, 3]`` object centre. obj_rot: ``[T, 3, 3]`` rest -> world.
        contacts: ``[T, 4]`` contact channels (left hand, right hand, left foot, right foot) or None.
        joint_rot: ``[T, 22, 3, 3]`` global joint rotations (needed for the SMPL-X mesh) or None.
    """

    joints: np.ndarray
    obj_com: np.ndarray
    obj_rot: np.ndarray
    contacts: np.ndarray | None = None
    joint_rot: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.joints = np.asarray(self.joints, dtype=np.float32)
        frames = len(self.joints)
        expected = {"joints": (frames, NUM_JOINTS, 3), "obj_com": (frames, 3), "obj_rot": (frames, 3, 3),
                    "contacts": (frames, 4), "joint_rot": (frames, 22, 3, 3)}
        for name, shape in expected.items():
            value = getattr(self, name)
            if value is None:
                continue
            value = np.asarray(value, dtype=np.float32)
            if value.shape != shape or frames == 0:
                raise ValueError(f"ViewerMotion.{name}: expected shape {list(shape)} (T = {frames} frames of "
                                 f"joints), got {list(value.shape)}")
            setattr(self, name, value)

    @property
    def frames(self) -> int:
        return len(self.joints)


@dataclass
class ViewerResult:
    """A result to view.

    Attributes:
        sample: the generated motion. ground_truth: the reference motion of the same window, or None.
        object_vertices: ``[V, 3]`` rest vertices of the object mesh and object_faces ``[F, 3]``, or None.
        obj_scale: object scale s (a posed vertex is ``obj_com + obj_rot @ (s (v - m))``, m the vertex mean).
        waypoints: ``[K, 3]`` given object centres, metres (z NaN where only x, y are given).
        waypoint_frames: ``[K]`` frames of the waypoints. name, text: sequence name and its sentence. fps: rate.
    """

    sample: ViewerMotion
    ground_truth: ViewerMotion | None = None
    object_vertices: np.ndarray | None = None
    object_faces: np.ndarray | None = None
    obj_scale: float = 1.0
    waypoints: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    waypoint_frames: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    name: str = ""
    text: str = ""
    fps: float = 30.0

    def __post_init__(self) -> None:
        if self.ground_truth is not None and self.ground_truth.frames != self.sample.frames:
            raise ValueError(f"ViewerResult: ground truth has {self.ground_truth.frames} frames, the sample "
                             f"{self.sample.frames}; pass motions of one window")
        if (self.object_vertices is None) != (self.object_faces is None):
            raise ValueError("ViewerResult: give object_vertices and object_faces together (or neither)")
        if self.object_vertices is not None:
            self.object_vertices = np.asarray(self.object_vertices, dtype=np.float64)
            self.object_faces = np.asarray(self.object_faces, dtype=np.int64)
            if (self.object_vertices.ndim != 2 or self.object_vertices.shape[1] != 3 or self.object_faces.ndim != 2
                    or self.object_faces.shape[1] != 3 or self.object_faces.max() >= len(self.object_vertices)):
                raise ValueError(f"ViewerResult: expected object_vertices [V, 3] and object_faces [F, 3] indexing "
                                 f"them, got {list(self.object_vertices.shape)} and {list(self.object_faces.shape)}")
        self.waypoints = np.asarray(self.waypoints, dtype=np.float32).reshape(-1, 3)
        self.waypoint_frames = np.asarray(self.waypoint_frames, dtype=np.int64).reshape(-1)
        if self.fps <= 0:
            raise ValueError(f"ViewerResult: fps must be > 0, got {self.fps}")

    @property
    def frames(self) -> int:
        return self.sample.frames

    def object_local_vertices(self) -> np.ndarray | None:
        """``[V, 3]`` float32: ``s (v - m)``, the mesh in the object's centred frame (posed by obj_com, obj_rot)."""
        if self.object_vertices is None:
            return None
        rest = self.object_vertices
        return (float(self.obj_scale) * (rest - rest.mean(axis=0))).astype(np.float32)


def _mesh_arrays(mesh: Any) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(mesh, (str, os.PathLike)):
        import trimesh

        path = Path(mesh).expanduser()
        if not path.is_file():
            raise FileNotFoundError(f"object mesh {path} does not exist; give a mesh file trimesh reads "
                                    "(.obj, .ply, .stl, ...)")
        mesh = trimesh.load_mesh(path, force="mesh")
    if hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
        return np.asarray(mesh.vertices), np.asarray(mesh.faces)
    vertices, faces = mesh
    return np.asarray(vertices), np.asarray(faces)


def _mesh_from_ply_folder(folder: Path, obj_com: np.ndarray, obj_rot: np.ndarray, scale: float):
    """The rest mesh behind a ``{stem}_ply/`` folder: its first frame ``t`` mapped back,
    ``v = obj_rot_t^T (p - obj_com_t) / s`` (the rest vertex mean is lost; the viewer centres the mesh anyway)."""
    import trimesh

    files = sorted(folder.glob("*.ply"))
    if not files:
        return None
    frame = int(files[0].stem.rsplit("_", 1)[-1])
    mesh = trimesh.load_mesh(files[0], process=False)
    rest = (np.asarray(mesh.vertices) - obj_com[frame]) @ obj_rot[frame] / float(scale)
    return rest, np.asarray(mesh.faces)


def result_from_arrays(
    arrays: Mapping[str, Any], *, mesh: Any = None, data_root: str | os.PathLike | None = None,
    ply_folder: str | os.PathLike | None = None, rest_mesh: str | os.PathLike | None = None,
) -> ViewerResult:
    """A :class:`ViewerResult` from the arrays of one exported ``.npz`` (keys of :mod:`mamihoi.viz.export`);
    ``rest_mesh`` (used when it exists) and ``ply_folder``: the files beside it (see the module docstring)."""
    missing = [k for k in ("global_jpos", "obj_com", "obj_rot") if k not in arrays]
    if missing:
        raise KeyError(f"result_from_arrays: missing key(s) {missing}; expected the arrays written by "
                       "mamihoi.viz.export (mamihoi predict / HOIPredictionWriter)")

    def motion(prefix: str) -> ViewerMotion:
        return ViewerMotion(arrays[f"{prefix}global_jpos"], arrays[f"{prefix}obj_com"], arrays[f"{prefix}obj_rot"],
                            arrays.get(f"{prefix}contacts"), arrays.get(f"{prefix}joint_rot"))

    scale = float(arrays.get("obj_scale", 1.0))
    sample = motion("")
    vertices = faces = None
    if mesh is not None:
        vertices, faces = _mesh_arrays(mesh)
    elif rest_mesh is not None and Path(rest_mesh).is_file():
        import trimesh

        vertices, faces = _mesh_arrays(trimesh.load_mesh(Path(rest_mesh), process=False))
    elif ply_folder is not None and Path(ply_folder).is_dir():
        found = _mesh_from_ply_folder(Path(ply_folder), sample.obj_com, sample.obj_rot, scale)
        vertices, faces = found if found is not None else (None, None)
    if vertices is None and data_root is not None and "object_name" in arrays:
        from mamihoi.data.objects import load_object_mesh

        vertices, faces = _mesh_arrays(load_object_mesh(data_root, str(arrays["object_name"])))
    return ViewerResult(
        sample=sample, ground_truth=motion("gt_") if "gt_global_jpos" in arrays else None,
        object_vertices=vertices, object_faces=faces, obj_scale=scale,
        waypoints=arrays.get("waypoints", np.zeros((0, 3))), waypoint_frames=arrays.get("waypoint_frames", []),
        name=str(arrays.get("seq_name", "")), text=str(arrays.get("text", "")), fps=float(arrays.get("fps", 30)),
    )


def list_results(folder: str | os.PathLike) -> list[Path]:
    """The ``.npz`` results in a folder, sorted by name."""
    return sorted(Path(folder).glob("*.npz"))


def describe_result(path: str | os.PathLike) -> dict[str, Any]:
    """What one exported ``.npz`` holds, without its motion: ``name`` (file stem), ``frames``, ``seed``,
    ``sampler``, ``steps`` (None where the file does not say), ``object`` and ``text``."""
    import json

    path = Path(path)
    with np.load(path, allow_pickle=False) as data:
        frames = int(data["global_jpos"].shape[0]) if "global_jpos" in data.files else None
        settings = json.loads(str(data["sampler"])) if "sampler" in data.files else {}
        text = str(data["text"]) if "text" in data.files else ""
        object_name = str(data["object_name"]) if "object_name" in data.files else ""
    seed = settings.get("seed")
    return {"name": path.stem, "frames": frames, "seed": seed if isinstance(seed, int) else None,
            "sampler": settings.get("sampler"), "steps": settings.get("steps"), "object": object_name, "text": text}


def load_result(
    path: str | os.PathLike, *, sequence: str | None = None, mesh: Any = None,
    data_root: str | os.PathLike | None = None,
) -> ViewerResult:
    """Load an exported ``.npz``, or one of a results folder (``sequence``: its file stem; default the first)."""
    path = Path(path).expanduser()
    if path.is_dir():
        files = list_results(path)
        if not files:
            raise FileNotFoundError(f"{path} holds no .npz result; give a file or folder written by "
                                    "`mamihoi predict` (HOIPredictionWriter)")
        if sequence is None:
            path = files[0]
        else:
            chosen = [f for f in files if f.stem == sequence]
            if not chosen:
                raise FileNotFoundError(f"no result {sequence!r} in {path}; choose from "
                                        f"{', '.join(f.stem for f in files[:20])}{' ...' if len(files) > 20 else ''}")
            path = chosen[0]
    elif not path.is_file():
        raise FileNotFoundError(f"{path} does not exist; give an .npz result or a folder of them")
    with np.load(path, allow_pickle=False) as data:
        arrays = {key: data[key] for key in data.files}
    return result_from_arrays(arrays, mesh=mesh, data_root=data_root, ply_folder=path.with_name(f"{path.stem}_ply"),
                              rest_mesh=path.with_name(f"{path.stem}_object.ply"))


def result_from_motion(
    motion: Any, index: int = 0, *, ground_truth: Any = None, mesh: Any = None, fps: float = 30.0,
    text: str = "", name: str = "",
) -> ViewerResult:
    """A :class:`ViewerResult` of window ``index`` of an :class:`~mamihoi.format.batch.HOIMotion` (and of its ground
    truth), valid frames only, in the motion's own frame (canonical for model outputs)."""
    length = int(motion.mask[index].sum())

    def one(m: Any) -> ViewerMotion:
        def take(x: Any) -> np.ndarray:
            return x[index, :length].detach().cpu().float().numpy()

        return ViewerMotion(take(m.joints), take(m.object_com), take(m.object_rot), take(m.contacts),
                            take(m.joint_rot))

    vertices, faces = _mesh_arrays(mesh) if mesh is not None else (None, None)
    return ViewerResult(one(motion), None if ground_truth is None else one(ground_truth), vertices, faces,
                        float(motion.object_scale[index]), name=name, text=text, fps=fps)
