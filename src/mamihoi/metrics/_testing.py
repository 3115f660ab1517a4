"""Test data and slow references for the metrics, used by tests/metrics and benchmarks/bench_metrics.py (not
public API): an offset box object with an analytic SDF grid, random plausible motions, and a slow per-frame
reference implementation (numpy loops, posed object vertices, scipy interpolation) that shares no code with
the rest of ``mamihoi.metrics``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
import trimesh
from scipy.interpolate import RegularGridInterpolator
from scipy.spatial.transform import Rotation

from mamihoi.body import skeleton as S
from mamihoi.format.batch import HOIMotion
from mamihoi.format.protocol import WAYPOINT_FRAMES
from mamihoi.data.objects import ObjectLibrary, SDFGrid

BOX_EXTENTS = (0.4, 0.3, 0.2)
BOX_OFFSET = (0.1, -0.05, 0.3)  # rest-frame centre of the box, so the rest vertex mean m is not 0
#: the foot joints 10 / 11 (the released floor and foot-height code calls them toes)
TOES: tuple[int, int] = (S.LEFT_FOOT, S.RIGHT_FOOT)
#: the middle-finger joints 22 / 23 (the released contact points)
MIDDLES: tuple[int, int] = (S.LEFT_MIDDLE, S.RIGHT_MIDDLE)


def box_sdf_values(points: np.ndarray, centre: np.ndarray, extents: np.ndarray) -> np.ndarray:
    """Exact signed distance to an axis-aligned box (negative inside), ``[..., 3] -> [...]``."""
    q = np.abs(points - centre) - extents / 2.0
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    inside = np.minimum(q.max(axis=-1), 0.0)
    return outside + inside


def box_library(*, subdivisions: int = 1, grid_dim: int = 33, names: tuple[str, ...] = ("box",)) -> ObjectLibrary:
    """An ``ObjectLibrary`` of offset boxes (one per name, each a bit larger) with analytic SDF grids.

    One subdivision puts a vertex at the centre of every face; the grid covers the box with 25 % margin.
    """
    meshes, grids = [], []
    for i, _ in enumerate(names):
        extents = np.asarray(BOX_EXTENTS) * (1.0 + 0.25 * i)
        centre = np.asarray(BOX_OFFSET)
        mesh = trimesh.creation.box(extents=extents)
        for _ in range(subdivisions):
            mesh = mesh.subdivide()
        mesh.apply_translation(centre)
        half = extents.max() * 0.75
        lo, hi = centre - half, centre + half
        axes = [np.linspace(lo[d], hi[d], grid_dim) for d in range(3)]
        points = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
        values = box_sdf_values(points, centre, extents).astype(np.float32)
        meshes.append(mesh)
        grids.append(SDFGrid(torch.from_numpy(values), torch.tensor(lo).float(), torch.tensor(hi).float()))
    return ObjectLibrary(list(names), meshes, grids, num_surface_points=8)


def random_rotations(rng: np.random.Generator, shape: tuple[int, ...], max_angle: float = np.pi) -> np.ndarray:
    """Random rotation matrices ``[*shape, 3, 3]`` with angles up to ``max_angle``."""
    axis = rng.normal(size=(*shape, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = rng.uniform(0, max_angle, size=(*shape, 1))
    return Rotation.from_rotvec((axis * angle).reshape(-1, 3)).as_matrix().reshape(*shape, 3, 3)


def random_motion_pair(
    library: ObjectLibrary,
    lengths: list[int],
    frames: int,
    *,
    seed: int = 0,
    points_per_hand: int = 6,
    dtype: torch.dtype = torch.float64,
    pad_value: float = float("nan"),
) -> tuple[HOIMotion, HOIMotion]:
    """A (prediction, target) pair of plausible random motions around the library's objects.

    Feet walk on a floor near z = 0 with some static phases; hands hover a few mm to cm from object vertices,
    partly inside the object; the object moves and rotates slowly; the prediction is the target plus noise.
    Padded frames hold ``pad_value`` (NaN by default: they must never leak into any value).
    """
    rng = np.random.default_rng(seed)
    batch = len(lengths)
    index = rng.integers(0, len(library), size=batch)
    scale = rng.uniform(0.8, 1.2, size=batch)
    mask = np.arange(frames)[None, :] < np.asarray(lengths)[:, None]

    step = rng.normal(scale=0.01, size=(batch, frames, S.NUM_JOINTS, 3))
    static = rng.random((batch, frames, S.NUM_JOINTS)) < 0.4
    step[static] = rng.normal(scale=0.001, size=(int(static.sum()), 3))
    joints = np.cumsum(step, axis=1) + rng.normal(scale=0.3, size=(batch, 1, S.NUM_JOINTS, 3))
    joints[..., 2] = np.abs(joints[..., 2] - joints[:, :1, :, 2]) * 0.3 + rng.uniform(-0.02, 0.02, (batch, 1, 1))
    obj_rot = np.einsum("btij,bjk->btik", random_rotations(rng, (batch, frames), 0.2), random_rotations(rng, (batch,)))
    com = np.cumsum(rng.normal(scale=0.01, size=(batch, frames, 3)), axis=1) + np.array([0.5, 0.0, 0.5])
    target_state = {"joints": joints, "object_com": com, "object_rot": obj_rot}
    pred_joints = joints + rng.normal(scale=0.02, size=joints.shape)
    # toes follow the target closely, so that the prediction has static toe phases and a non-trivial floor
    toes = list(TOES)
    pred_joints[:, :, toes] = joints[:, :, toes] + 0.05 * (pred_joints[:, :, toes] - joints[:, :, toes])
    drift = 0.3 * np.minimum(np.arange(frames)[None, :] / np.maximum(np.asarray(lengths)[:, None] - 1, 1), 1.0)
    pred_state = {
        "joints": pred_joints,
        # noise, plus for every third sequence (1, 4, ...) a drift that ends 30 cm off target: fails TSR
        "object_com": com + rng.normal(scale=0.05, size=com.shape)
        + (np.arange(batch) % 3 == 1)[:, None, None] * drift[:, :, None] * [1.0, 0, 0],
        "object_rot": np.einsum("btij,btjk->btik", random_rotations(rng, (batch, frames), 0.3), obj_rot),
    }

    def build(state: dict) -> HOIMotion:
        hands = np.empty((batch, frames, 2, points_per_hand, 3))
        for b in range(batch):
            verts = np.asarray(library.meshes[index[b]].vertices)
            local = verts[rng.integers(0, len(verts), size=(frames, 2, points_per_hand))] - verts.mean(0)
            local = local + rng.normal(scale=0.006, size=local.shape)
            hands[b] = state["object_com"][b, :, None, None] + scale[b] * np.einsum(
                "tij,thpj->thpi", state["object_rot"][b], local
            )
        joints = state["joints"].copy()
        # middle-finger joints near the hand points (the reference definition's contact points)
        joints[:, :, list(MIDDLES)] = hands.mean(axis=3) + rng.normal(scale=0.02, size=(batch, frames, 2, 3))
        values = {**state, "joints": joints, "hand_points": hands,
                  "joint_rot": random_rotations(rng, (batch, frames, S.NUM_ROT_JOINTS))}
        tensors = {}
        for name, value in values.items():
            value = value.copy()
            value[~mask] = pad_value
            tensors[name] = torch.tensor(value, dtype=dtype)
        return HOIMotion(
            contacts=torch.zeros(batch, frames, 4, dtype=dtype),
            mask=torch.from_numpy(mask),
            object_index=torch.from_numpy(index),
            object_scale=torch.tensor(scale, dtype=dtype),
            hand_points_source="smplx",
            **tensors,
        )

    return build(pred_state), build(target_state)


# ---------------------------------------------------------------------------------------------------------------
# slow reference: one sequence at a time, one frame at a time
# ---------------------------------------------------------------------------------------------------------------


def slow_dbscan_labels(x: np.ndarray, eps: float, min_samples: int) -> np.ndarray:
    """DBSCAN labels by the textbook O(n^2) expansion in scikit-learn's order: points visited in input order,
    each unlabelled core point starts a cluster that grows through the neighbourhoods of its core points
    (labels assigned when popped); neighbourhoods are inclusive, ``|x_i - x_j| <= eps``; noise is -1."""
    n = len(x)
    neighbours = [[j for j in range(n) if abs(x[i] - x[j]) <= eps] for i in range(n)]
    core = [len(nb) >= min_samples for nb in neighbours]
    labels = [-1] * n
    cluster = 0
    for i in range(n):
        if labels[i] != -1 or not core[i]:
            continue
        stack = [i]
        while stack:
            k = stack.pop()
            if labels[k] != -1:
                continue
            labels[k] = cluster
            if core[k]:
                stack.extend(j for j in neighbours[k] if labels[j] == -1)
        cluster += 1
    return np.asarray(labels)


def slow_lowest_median(x: np.ndarray, eps: float = 0.005, min_samples: int = 3) -> float:
    """lijiaman/chois_release ``evaluation_metrics.py``, ``determine_floor_height_and_contacts``: the smallest
    ``np.median`` over ``np.unique(labels)``, the noise label -1 included."""
    labels = slow_dbscan_labels(x, eps, min_samples)
    return min(float(np.median(x[labels == label])) for label in np.unique(labels))


def slow_floor(joints: np.ndarray, quantile: float | None = None) -> float:
    """``determine_floor_height_and_contacts`` re-derived for one unpadded sequence ``[T, J, 3]``: toe joints
    10 / 11 (:data:`TOES`), 3-D step to the next frame (the last frame repeats the last step) < 5 mm is static,
    heights of the left toe's static frames then the right toe's, DBSCAN eps 5 mm, min_samples 3; 0 without
    static samples (and, where the released code fails, for a single frame). ``quantile``: that quantile instead."""
    if len(joints) < 2:
        return 0.0
    heights = []
    for toe in TOES:
        vel = np.linalg.norm(joints[1:, toe] - joints[:-1, toe], axis=1)
        vel = np.append(vel, vel[-1])
        heights.append(joints[:, toe, 2][vel < 0.005])
    static = np.concatenate(heights)
    if not len(static):
        return 0.0
    return slow_lowest_median(static) if quantile is None else float(np.quantile(static, quantile))


def _sdf_interpolator(grid: SDFGrid):
    values = grid.values.double().numpy()
    lo, hi = grid.bounds_min.double().numpy(), grid.bounds_max.double().numpy()
    axes = [np.linspace(lo[d], hi[d], values.shape[d]) for d in range(3)]
    interp = RegularGridInterpolator(axes, values, method="linear")

    def query(p: np.ndarray) -> np.ndarray:
        clamped = np.clip(p, lo, hi)
        return interp(clamped) + np.linalg.norm(p - clamped, axis=-1)

    return query


def reference_metrics(
    prediction: HOIMotion,
    target: HOIMotion,
    library: ObjectLibrary,
    *,
    contact_definition: str = "paper",
    penetration_reduction: str = "paper",
    released_rotation_bug: bool = False,
    floor_height: float | None = None,
    foot_height_definition: str = "paper",
    floor_quantile: float | None = None,
    contact_averaging: str = "sequence",
) -> dict[str, float]:
    """Every ``HOIMetrics`` column by per-frame loops over posed object vertices (per-sequence averaging, or
    for ``contact_averaging="frame"`` contact counts pooled over the frames of all sequences).

    D_hand is the hand definition (closest hand point on ground-truth contact frames)."""
    thr = 0.004 if contact_definition == "paper" else 0.05
    rows: dict[str, list[float]] = {}
    pooled = {"tp": 0, "fp": 0, "fn": 0, "pred": 0, "frames": 0}

    def add(key: str, value: float | None) -> None:
        rows.setdefault(key, [])
        if value is not None:
            rows[key].append(value)

    def hands_of(motion: HOIMotion, b: int, length: int) -> np.ndarray:
        if contact_definition == "reference":
            return motion.joints[b, :length, list(MIDDLES)].double().numpy()[:, :, None, :]
        return motion.hand_points[b, :length].double().numpy()

    for b in range(prediction.batch_size):
        length = int(prediction.mask[b].sum())
        p = {k: getattr(prediction, k)[b, :length].double().numpy() for k in ("joints", "object_com", "object_rot")}
        g = {k: getattr(target, k)[b, :length].double().numpy() for k in ("joints", "object_com", "object_rot")}
        obj = int(prediction.object_index[b])
        s_pred, s_gt = float(prediction.object_scale[b]), float(target.object_scale[b])
        verts = np.asarray(library.meshes[obj].vertices, dtype=np.float64)
        mean = verts.mean(0)

        add("Ts_cm", 100 * np.linalg.norm(p["object_com"][0] - g["object_com"][0]))
        add("Te_cm", 100 * np.linalg.norm(p["object_com"][-1] - g["object_com"][-1]))
        wp = [np.linalg.norm(p["object_com"][t, :2] - g["object_com"][t, :2]) for t in WAYPOINT_FRAMES
              if t < length]
        add("Txy_cm", 100 * float(np.mean(wp)) if wp else None)

        estimated = slow_floor(p["joints"], floor_quantile)
        floor = estimated if floor_height is None else floor_height
        ground = 0.0 if floor_height is None else floor_height
        slide = []
        for joint, limit in ((S.LEFT_ANKLE, 0.08), (S.RIGHT_ANKLE, 0.08), (S.LEFT_FOOT, 0.04), (S.RIGHT_FOOT, 0.04)):
            total = 0.0
            for t in range(length - 1):
                h = p["joints"][t, joint, 2] - floor
                if h < limit:
                    d = np.linalg.norm(p["joints"][t + 1, joint, :2] - p["joints"][t, joint, :2])
                    total += abs(d * (2 - 2 ** (h / limit)))
            slide.append(total / length)
        add("FS_cm", 100 * float(np.mean(slide)))
        if foot_height_definition == "paper":
            add("Hfeet_cm", 100 * float(np.mean(p["joints"][:, list(TOES), 2] - ground)))
        else:
            add("Hfeet_cm", 100 * (estimated - ground))

        def hand_dists(motion_np: dict, hands: np.ndarray, scale: float) -> np.ndarray:
            out = np.empty((length, hands.shape[1]))
            for t in range(length):
                posed = motion_np["object_com"][t] + scale * (verts - mean) @ motion_np["object_rot"][t].T
                for h in range(hands.shape[1]):
                    d = np.linalg.norm(hands[t, h][:, None, :] - posed[None, :, :], axis=-1)
                    out[t, h] = d.min()
            return out

        pd = hand_dists(p, hands_of(prediction, b, length), s_pred)
        gd = hand_dists(g, hands_of(target, b, length), s_gt)
        tp = fp = fn = 0
        pred_frames = 0
        for t in range(length):
            pc, gc = bool((pd[t] < thr).any()), bool((gd[t] < thr).any())
            tp += pc and gc
            fp += pc and not gc
            fn += gc and not pc
            pred_frames += pc
        for key, value in (("tp", tp), ("fp", fp), ("fn", fn), ("pred", pred_frames), ("frames", length)):
            pooled[key] += value
        prec = tp / (tp + fp) if tp + fp else 0.0
        rec = tp / (tp + fn) if tp + fn else 0.0
        add("Cprec", prec)
        add("Crec", rec)
        add("CF1", 2 * prec * rec / (prec + rec) if prec + rec else 0.0)
        add("Cpct", pred_frames / length)
        on = [pd[t].min() for t in range(length) if (gd[t] < thr).any()]
        add("Dhand_cm", 100 * float(np.mean(on)) if on else None)
        reached = np.linalg.norm(p["object_com"][-1] - g["object_com"][-1]) < 0.2
        held = all(
            pd[t].min() < 0.15
            for t in range(length - 1)
            if np.linalg.norm(g["object_com"][t + 1] - g["object_com"][t]) > 0.15 / 30
        )
        add("TSR", float(reached and held))

        query = _sdf_interpolator(library.sdf_grids[obj])
        hand_pts = prediction.hand_points[b, :length].double().numpy().reshape(length, -1, 3)
        per_frame = []
        for t in range(length):
            rot = p["object_rot"][t]
            rot = rot if released_rotation_bug else rot.T
            rest = (hand_pts[t] - p["object_com"][t]) @ rot.T / s_pred + mean
            depth = np.abs(np.minimum(query(rest) * s_pred, 0.0))
            per_frame.append(np.sum(depth) if penetration_reduction == "paper" else np.mean(depth))
        add("Phand_cm", 100 * float(np.mean(per_frame)))

        rel_p = p["joints"] - p["joints"][:, :1]
        rel_g = g["joints"] - g["joints"][:, :1]
        add("MPJPE_cm", 100 * float(np.linalg.norm(rel_p - rel_g, axis=-1).mean()))
        add("Troot_cm", 100 * float(np.linalg.norm(p["joints"][:, 0] - g["joints"][:, 0], axis=-1).mean()))
        add("Tobj_cm", 100 * float(np.linalg.norm(p["object_com"] - g["object_com"], axis=-1).mean()))
        errs = [np.linalg.norm(p["object_rot"][t] @ np.linalg.inv(g["object_rot"][t]) - np.eye(3), "fro")
                for t in range(length)]
        add("Oobj", float(np.mean(errs)))
    out = {k: float(np.mean(v)) if v else 0.0 for k, v in rows.items()}
    if contact_averaging == "frame":
        tp, fp, fn = pooled["tp"], pooled["fp"], pooled["fn"]
        prec = tp / (tp + fp) if tp + fp else 0.0
        rec = tp / (tp + fn) if tp + fn else 0.0
        out.update(Cprec=prec, Crec=rec, CF1=2 * prec * rec / (prec + rec) if prec + rec else 0.0,
                   Cpct=pooled["pred"] / pooled["frames"])
    return out


# ---------------------------------------------------------------------------------------------------------------
# transformations of whole batches
# ---------------------------------------------------------------------------------------------------------------


def transform_scene(motion: HOIMotion, angle: float, shift: tuple[float, float]) -> HOIMotion:
    """Rotate everything about z by ``angle`` and translate horizontally by ``shift``."""
    c, s = np.cos(angle), np.sin(angle)
    rz = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=motion.joints.dtype)
    t = torch.tensor([shift[0], shift[1], 0.0], dtype=motion.joints.dtype)
    changes = {
        "joints": motion.joints @ rz.T + t,
        "joint_rot": rz @ motion.joint_rot,
        "object_com": motion.object_com @ rz.T + t,
        "object_rot": rz @ motion.object_rot,
    }
    if motion.hand_points is not None:
        changes["hand_points"] = motion.hand_points @ rz.T + t
    return dataclasses.replace(motion, **changes)


def select(motion: HOIMotion, rows: list[int] | slice) -> HOIMotion:
    """The sequences ``rows`` of a batch."""
    changes = {
        f.name: getattr(motion, f.name)[rows]
        for f in dataclasses.fields(motion)
        if isinstance(getattr(motion, f.name), torch.Tensor)
    }
    return dataclasses.replace(motion, **changes)


def pad(motion: HOIMotion, extra: int, value: float = 1e3) -> HOIMotion:
    """Append ``extra`` padded frames holding ``value``."""
    changes = {}
    for f in dataclasses.fields(motion):
        x = getattr(motion, f.name)
        if not isinstance(x, torch.Tensor) or x.dim() < 2 or f.name in ("object_index", "object_scale"):
            continue
        tail = torch.full((x.shape[0], extra, *x.shape[2:]), value, dtype=x.dtype) if x.is_floating_point() \
            else torch.zeros((x.shape[0], extra, *x.shape[2:]), dtype=x.dtype)
        changes[f.name] = torch.cat([x, tail], dim=1)
    return dataclasses.replace(motion, **changes)
