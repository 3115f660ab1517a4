"""Write small FullBodyManipulation-format folders with random smooth motion (reader / window / datamodule tests).

Not the synthetic generator: the motion is random-smooth (no physical meaning), which is all the reader and the
window code need. Every field has the key, shape and dtype the released loader reads (lijiaman/chois_release
manip/data/cano_traj_dataset.py, ``CanoObjectTrajDataset``: obj_trans as T x 3 x 1, betas 1 x 16).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

import joblib
import numpy as np

from mamihoi.body.skeleton import DEFAULT_REST_OFFSETS

TRAIN_FILE = "train_diffusion_manip_seq_joints24.p"
TEST_FILE = "test_diffusion_manip_seq_joints24.p"


def smooth_noise(rng: np.random.Generator, T: int, dim: int, scale: float, knots: int = 6) -> np.ndarray:
    """``[T, dim]`` smooth random curves: cubic-ish interpolation of a few random knots."""
    x = np.linspace(0, 1, knots)
    values = rng.normal(0, scale, size=(knots, dim))
    t = np.linspace(0, 1, T)
    return np.stack([np.interp(t, x, values[:, d]) for d in range(dim)], axis=1)


def axis_angle_matrix(aa: np.ndarray) -> np.ndarray:
    """Rodrigues, ``[..., 3] -> [..., 3, 3]`` (numpy, for writing object rotations)."""
    angle = np.linalg.norm(aa, axis=-1, keepdims=True)
    axis = aa / np.maximum(angle, 1e-12)
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    zero = np.zeros_like(x)
    K = np.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=-1).reshape(*aa.shape[:-1], 3, 3)
    s, c = np.sin(angle)[..., None], np.cos(angle)[..., None]
    return np.eye(3) + s * K + (1 - c) * (K @ K)


def fake_record(seq_name: str, T: int, rng: np.random.Generator, *, scale: float = 1.0) -> dict:
    """One record with every key of the release, random smooth motion, ``T`` frames."""
    heading = rng.uniform(-np.pi, np.pi)
    root_orient = np.zeros((T, 3))
    root_orient[:, 2] = heading + smooth_noise(rng, T, 1, 0.5)[:, 0]
    root_orient[:, :2] += smooth_noise(rng, T, 2, 0.1)
    trans = np.cumsum(smooth_noise(rng, T, 3, 0.01), axis=0) + rng.normal(0, 1.0, 3)
    trans[:, 2] = 0.95 + 0.02 * smooth_noise(rng, T, 1, 1.0)[:, 0]
    obj_rot = axis_angle_matrix(smooth_noise(rng, T, 3, 0.6))
    obj_trans = trans + np.array([0.3, 0.3, -0.4]) + smooth_noise(rng, T, 3, 0.1)
    return {
        "seq_name": seq_name,
        "betas": rng.normal(0, 1, (1, 16)),
        "gender": "male" if rng.random() < 0.5 else "female",
        "trans": trans,
        "root_orient": root_orient,
        "pose_body": smooth_noise(rng, T, 63, 0.3),
        "rest_offsets": DEFAULT_REST_OFFSETS.double().numpy() * rng.uniform(0.9, 1.1),
        "trans2joint": rng.normal(0, 0.02, 3),
        "obj_trans": obj_trans[:, :, None],
        "obj_rot": obj_rot,
        "obj_scale": np.full(T, scale),
        "obj_com_pos": obj_trans,  # an extra key of the release: must be ignored
    }


def write_box_mesh(root: Path, name: str, extents: Sequence[float] = (0.4, 0.3, 0.5)) -> None:
    import trimesh

    folder = root / "captured_objects"
    folder.mkdir(parents=True, exist_ok=True)
    mesh = trimesh.creation.box(extents=extents)
    mesh.apply_translation([0.05, -0.02, 0.1])  # rest vertex mean off the origin
    mesh.export(folder / f"{name}_cleaned_simplified.obj")


def write_fake_dataset(
    root: Path | str,
    *,
    objects: Sequence[str] = ("largebox", "smalltable"),
    train_subjects: Sequence[int] = (1, 2),
    test_subjects: Sequence[int] = (16,),
    lengths: Sequence[int] = (150, 95),
    seed: int = 0,
    skipped_objects: Sequence[str] = ("vacuum",),
) -> dict[str, dict]:
    """Write a complete small dataset under ``root``; returns ``{"train": records, "test": records}``.

    Each subject gets one sequence per object per entry of ``lengths`` (``sub{N}_{object}_{k}``).
    ``skipped_objects`` sequences are written to the train file too (with no mesh, text or contacts).
    """
    root = Path(root)
    rng = np.random.default_rng(seed)
    (root / "omomo_text_anno_json_data").mkdir(parents=True, exist_ok=True)
    (root / "contact_labels_w_semantics_npy_files").mkdir(parents=True, exist_ok=True)
    for name in objects:
        write_box_mesh(root, name)
    out: dict[str, dict] = {"train": {}, "test": {}}
    for split, subjects in (("train", train_subjects), ("test", test_subjects)):
        for subject in subjects:
            for name in objects:
                for k, T in enumerate(lengths):
                    seq = f"sub{subject}_{name}_{k:03d}"
                    record = fake_record(seq, T, rng, scale=float(rng.uniform(0.8, 1.2)))
                    out[split][len(out[split])] = record
                    (root / "omomo_text_anno_json_data" / f"{seq}.json").write_text(
                        json.dumps({seq: f"Lift the {name} and put it down."}))
                    contacts = (rng.random((T, 4)) < 0.3).astype(np.float32)
                    np.save(root / "contact_labels_w_semantics_npy_files" / f"{seq}.npy", contacts)
    for name in skipped_objects:
        out["train"][len(out["train"])] = {"seq_name": f"sub1_{name}_000", "obj_bottom_trans": np.zeros((3, 3))}
    joblib.dump(out["train"], root / TRAIN_FILE)
    joblib.dump(out["test"], root / TEST_FILE)
    return out


def rewrite_pickle(root: Path | str, split: str, records: dict) -> None:
    joblib.dump(records, Path(root) / (TRAIN_FILE if split == "train" else TEST_FILE))
