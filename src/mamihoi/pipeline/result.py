"""What a generation returns: :class:`HOIResult` (motion, per-frame world arrays, the inputs used) and its files.

A sample's ``seq_name`` says what it is: ``{prompt slug}_{object}_seed{seed}`` (:func:`sample_names`).
``save(folder)`` writes, per sample ``{seq_name}``: ``{seq_name}.npz`` (the keys of :mod:`mamihoi.viz.export`
without the ``gt_*`` ones: ``seq_name`` and ``global_jpos`` are what the CHOIS text-motion evaluator reads),
``{seq_name}_object.ply`` (the object's rest mesh, which ``obj_com``/``obj_rot`` pose; what ``mamihoi view``
draws), ``{seq_name}_ply/object_XXXX.ply`` (the posed object of every ``ply_every``-th frame), ``{seq_name}.gif``
(a preview), with ``viewer=True`` ``{seq_name}.html`` (the interactive viewer page,
:meth:`mamihoi.viz.viewer.HOIViewer.export_html`: one file that opens offline) and, for the whole call,
``inputs.json``. The folder appears complete or not at all: everything is
written into a temporary sibling that is renamed at the end; an existing folder is refused unless
``overwrite=True``.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mamihoi._io import atomic_folder
from mamihoi.format.batch import HOIMotion
from mamihoi.pipeline.objects import GenerationObject

__all__ = ["HOIResult", "result_arrays", "sample_names", "prompt_slug"]

#: longest prompt part of a sample name, characters (cut at a word boundary)
SLUG_CHARS = 40


def prompt_slug(prompt: str, max_chars: int = SLUG_CHARS) -> str:
    """``"A person pushes the chair, slowly!"`` -> ``"a-person-pushes-the-chair-slowly"``: lower-case letters and
    digits, words joined by ``-``, cut to ``max_chars`` at a word boundary (``"prompt"`` when nothing is left)."""
    words = re.findall(r"[a-z0-9]+", prompt.lower())
    slug = ""
    for word in words:
        longer = f"{slug}-{word}" if slug else word
        if len(longer) > max_chars:
            slug = slug or word[:max_chars]
            break
        slug = longer
    return slug or "prompt"


def sample_names(prompts: Sequence[str], seeds: Sequence[int], object_name: str) -> list[str]:
    """The name of every sample of a call, prompt-major (as :class:`~mamihoi.pipeline.HOIPipeline` orders them):
    ``{prompt slug}_{object}_seed{seed}``, e.g. ``push-the-chair-to-the-table_chair_seed0``. Names are unique
    within a call: a repeated one (the same prompt and seed twice, or two prompts cut to one slug) gets ``_2``,
    ``_3``..."""
    names: list[str] = []
    for prompt in prompts:
        for seed in seeds:
            base = name = f"{prompt_slug(prompt)}_{object_name}_seed{int(seed)}"
            copy = 1
            while name in names:
                copy += 1
                name = f"{base}_{copy}"
            names.append(name)
    return names


def result_arrays(output: dict[str, Any]) -> list[dict[str, np.ndarray]]:
    """World-frame npz arrays of every sample of a ``predict_step``-like output (no ground truth: ``gt_*`` dropped)."""
    from mamihoi.viz.export import sequence_arrays

    count = len(output["batch"]["seq_name"])
    seeds = output.get("seed")
    seeds = list(seeds) if isinstance(seeds, (list, tuple)) else [seeds] * count
    paired = {**output, "target": output["prediction"]}  # sequence_arrays pairs a target; generation has none
    return [{k: v for k, v in sequence_arrays({**paired, "seed": seeds[i]}, i).items() if not k.startswith("gt_")}
            for i in range(count)]


@dataclass
class HOIResult:
    """Generated interactions.

    Attributes:
        motion: :class:`HOIMotion` ``[B, T, ...]`` in each window's canonical frame (``canon_rot``/``canon_trans``
            of ``arrays`` map it to the world); a sequence longer than the window is in the world frame (its
            ``canon_rot`` is the identity).
        arrays: per sample, the world-frame arrays of its npz (``global_jpos [T, 24, 3]``, ``joint_rot``,
            ``obj_com [T, 3]``, ``obj_rot [T, 3, 3]``, ``contacts [T, 4]``, ``waypoints``...), T its valid frames.
        inputs: per sample, its name and the inputs it was generated from (JSON-ready: text, object, poses,
            waypoints, seed, sampler settings with the steps used, checkpoint).
        objects: per sample, its :class:`GenerationObject` (the rest mesh the arrays pose).
        sample: ``[B, T, 220]`` the raw normalised samples (None for sequences longer than the window: each of
            their windows has its own).
    """

    motion: HOIMotion
    arrays: list[dict[str, np.ndarray]]
    inputs: list[dict[str, Any]]
    objects: list[GenerationObject]
    sample: torch.Tensor | None = None
    files: list[Path] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.arrays)

    def __getitem__(self, index: int) -> HOIResult:
        """Sample ``index`` alone (e.g. ``start=result[2]`` to continue one of several samples)."""
        from mamihoi.viz.export import _select

        if not -len(self) <= index < len(self):
            raise IndexError(f"HOIResult: sample {index} of {len(self)}")
        index %= len(self)
        return HOIResult(motion=_select(self.motion, index), arrays=[self.arrays[index]], inputs=[self.inputs[index]],
                         objects=[self.objects[index]],
                         sample=None if self.sample is None else self.sample[index:index + 1])

    @property
    def seq_names(self) -> list[str]:
        return [str(a["seq_name"]) for a in self.arrays]

    def object_vertices(self, index: int) -> np.ndarray:
        """``[T, V, 3]`` world vertices of sample ``index``'s object in every frame."""
        from mamihoi.viz.export import object_vertices

        a = self.arrays[index]
        return object_vertices(self.objects[index].vertices, a["obj_com"], a["obj_rot"], float(a["obj_scale"]))

    def last_state(self, index: int) -> dict[str, np.ndarray]:
        """The last frame of sample ``index`` (world): ``joints [24, 3]``, ``joint_rot [22, 3, 3]``,
        ``object_com [3]``, ``object_rot [3, 3]``, ``rest_offsets [24, 3]``: where a next generation starts."""
        a = self.arrays[index]
        return {"joints": a["global_jpos"][-1].astype(np.float64), "joint_rot": a["joint_rot"][-1].astype(np.float64),
                "object_com": a["obj_com"][-1].astype(np.float64), "object_rot": a["obj_rot"][-1].astype(np.float64),
                "rest_offsets": np.asarray(a["rest_offsets"], np.float64)}

    def save(self, folder: str | os.PathLike, *, overwrite: bool = False, ply: bool = True, gif: bool = True,
             viewer: bool = False, ply_every: int = 1, gif_stride: int = 2) -> list[Path]:
        """Write every sample's files to ``folder`` (see the module docstring); returns the paths written.

        ``viewer``: also write each sample's viewer page (needs viser: ``pip install 'mamihoi[viewer]'``).
        Raises FileExistsError when ``folder`` exists and ``overwrite`` is False, ImportError when ``viewer`` is
        asked for without viser (both before writing anything).
        """
        folder = Path(folder).expanduser()
        if folder.exists() and not overwrite:
            raise FileExistsError(f"output folder {folder} exists; choose another or pass overwrite=True "
                                  "(--overwrite) to replace it")
        if ply_every < 1 or gif_stride < 1:
            raise ValueError(f"ply_every and gif_stride must be >= 1, got {ply_every}, {gif_stride}")
        if viewer:
            from mamihoi.viz.viewer import require_viser

            require_viser()
        with atomic_folder(folder) as staging:
            names = self._write_all(staging, ply=ply, gif=gif, ply_every=ply_every, gif_stride=gif_stride)
            if viewer:
                names += _write_viewer_page(staging, self)
        self.files = [folder / n for n in names]
        return self.files

    def _write_all(self, staging: Path, *, ply: bool, gif: bool, ply_every: int, gif_stride: int) -> list[str]:
        import trimesh

        from mamihoi.viz.export import write_npz, write_ply_sequence

        names = []
        for i, (arrays, obj) in enumerate(zip(self.arrays, self.objects)):
            stem = str(arrays["seq_name"])
            write_npz(staging / f"{stem}.npz", arrays)
            trimesh.Trimesh(vertices=obj.vertices, faces=obj.faces, process=False).export(
                staging / f"{stem}_object.ply", file_type="ply")  # staging: the folder appears whole or not at all
            names += [f"{stem}.npz", f"{stem}_object.ply"]
            verts = self.object_vertices(i) if (ply or gif) else None
            if ply:
                write_ply_sequence(staging / f"{stem}_ply", verts, obj.faces, every=ply_every, prefix="object")
                names.append(f"{stem}_ply")
            if gif:
                _write_gif(staging / f"{stem}.gif", arrays, verts, obj, gif_stride)
                names.append(f"{stem}.gif")
        (staging / "inputs.json").write_text(json.dumps(self.inputs, indent=1, default=_plain))
        return names + ["inputs.json"]


def _write_gif(path: Path, arrays: dict[str, np.ndarray], verts: np.ndarray, obj: GenerationObject,
               stride: int) -> None:
    from mamihoi.viz.preview import PreviewPanel, preview_faces, render_preview

    index, faces = preview_faces(obj.vertices, obj.faces, max_faces=500)
    panel = PreviewPanel("generated", arrays["global_jpos"], verts[:, index], arrays["contacts"])
    render_preview(path, [panel], faces=faces, waypoints=arrays["waypoints"], title=str(arrays["text"]),
                   stride=stride)


def _write_viewer_page(folder: Path, result: HOIResult) -> list[str]:
    """``{seq_name}.html``, the interactive viewer page of every sample, with its real object mesh."""
    from mamihoi.viz.viewer import HOIViewer, result_from_arrays

    names = []
    for arrays, obj in zip(result.arrays, result.objects):
        stem = str(arrays["seq_name"])
        HOIViewer(result_from_arrays(arrays, mesh=(obj.vertices, obj.faces))).export_html(folder / f"{stem}.html")
        names.append(f"{stem}.html")
    return names


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.integer, np.floating)):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")

