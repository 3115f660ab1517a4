"""``HOIPipeline``: generate a user's interaction from a trained checkpoint, diffusers-style.

    pipe = HOIPipeline.from_checkpoint("last.ckpt", device="cuda")
    result = pipe("a person pushes the chair forward", object="chair.obj", waypoints="path.json", seed=[0, 1])
    result.save("outputs/chair")

Everything the model needs beyond the weights comes from the checkpoint: the normalisation statistics, the
datamodule's settings (window length, canonical heading rule, text encoder, BPS target and basis, SDF grid size).
A call builds one window per sample (prompt x seed) the way the datamodule builds a test window
(:mod:`mamihoi.pipeline.window`) and samples it with the module's own sampling (EMA weights and the checkpoint's
reconstruction guidance included). Each sample draws its noise from its own generator seeded by its seed, so a
sample does not depend on what else is in the batch.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mamihoi.data.objects import ObjectLibrary
from mamihoi.format.representation import Representation
from mamihoi.pipeline.inputs import Pose, check_text, check_waypoints, parse_pose, read_waypoints
from mamihoi.pipeline.long import DEFAULT_OVERLAP, PosedBPS, long_inputs, long_output
from mamihoi.pipeline.objects import GenerationObject, load_object, object_assets
from mamihoi.pipeline.result import HOIResult, result_arrays, sample_names
from mamihoi.pipeline.start import RULES, default_start
from mamihoi.pipeline.window import WindowRequest, standing_pose, window_batch

__all__ = ["HOIPipeline", "DEFAULT_SAMPLER"]

DEFAULT_SAMPLER = "dpmpp"


def _check_checkpoint(payload: Mapping[str, Any], path: str) -> dict[str, Any]:
    """The datamodule settings of a HOIDiffusionModule checkpoint; a one-line CheckpointError otherwise."""
    from mamihoi.lightning._cli_support import CheckpointError

    denoiser = payload.get("hyper_parameters", {}).get("denoiser")
    if not isinstance(denoiser, Mapping) or "class_path" not in denoiser:
        raise CheckpointError(f"{path}: not a HOIDiffusionModule checkpoint with a stored denoiser config (from "
                              "another configuration or library?); train with `mamihoi fit`")
    data = payload.get("datamodule_hyper_parameters")
    if not isinstance(data, Mapping) or not {"window", "windows"} & set(data):  # flat (earlier) or grouped
        raise CheckpointError(f"{path}: holds no HOIDataModule settings (window, text encoder, BPS); generation "
                              "needs a checkpoint of a fit with mamihoi.data.datamodule.HOIDataModule")
    if "normalisation" not in payload.get("mamihoi", {}):
        raise CheckpointError(f"{path}: holds no normalisation statistics (checkpoint['mamihoi']); it was not written "
                              "by a HOIDiffusionModule fit")
    return dict(data)


def _rot_z(degrees: float) -> np.ndarray:
    c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class HOIPipeline:
    """A trained :class:`~mamihoi.lightning.HOIDiffusionModule` ready to generate (see the module docstring).

    Args:
        module: the trained module (with its normalisation statistics).
        data_settings: the datamodule's hyperparameters (its ``windows``, ``text``, ``bps``, ``sdf`` groups and
            ``root``; the flat keys of earlier checkpoints are read too, :func:`mamihoi.data.options.upgrade_settings`).
        device: where the denoiser runs.
        cache_dir: cache of user objects' BPS targets and SDF grids (default ``~/.cache/mamihoi/objects``).
        text_cache_dir: cache of text embeddings (default ``~/.cache/mamihoi/text_embeddings``).
        checkpoint: the checkpoint path (recorded in the results).
    """

    def __init__(self, module, data_settings: Mapping[str, Any], *, device: str | torch.device = "cpu",
                 cache_dir: str | os.PathLike | None = None, text_cache_dir: str | os.PathLike | None = None,
                 checkpoint: str | None = None) -> None:
        from mamihoi.data.bps import basis_points, load_basis
        from mamihoi.data.options import GROUPS, as_group, upgrade_settings
        from mamihoi.lightning._cli_support import CheckpointError
        from mamihoi.data.text_encoder import CLIPTextEncoder

        self.module = module.to(torch.device(device)).eval()
        self.settings = upgrade_settings(data_settings)
        #: the datamodule's option groups (``windows``, ``text``, ``bps``, ``sdf``, ``reader``)
        self.data_options = {name: as_group(name, self.settings[name]) for name in GROUPS}
        windows, text, bps = (self.data_options[name] for name in ("windows", "text", "bps"))
        self.device, self.cache_dir, self.checkpoint = torch.device(device), cache_dir, checkpoint
        self.window, self.heading = windows.length, windows.canonical_heading
        self.representation = Representation(module.normalisation)  # CPU copy: batches are built on the CPU
        self.basis = load_basis(bps.basis) if bps.basis else basis_points()
        self.text_encoder = CLIPTextEncoder(text.model_name, pretrained=text.pretrained, normalise=text.normalise,
                                            cache_dir=text_cache_dir)
        denoiser = self.module.denoiser
        where = checkpoint or "the module"
        for name, have, want in (("text_dim", self.text_encoder.embedding_dim, getattr(denoiser, "text_dim", None)),
                                 ("bps_points", self.basis.shape[0], getattr(denoiser, "bps_points", None))):
            if want is not None and have != want:
                raise CheckpointError(f"{where}: the denoiser takes {name}={want} but its data settings give {have}; "
                                      "the checkpoint mixes two configurations")
        max_frames = getattr(denoiser, "hparams", {}).get("backbone", {}).get("max_frames")
        if max_frames is not None and max_frames < self.window:
            raise CheckpointError(f"{where}: window {self.window} exceeds the denoiser's max_frames={max_frames}")

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike, device: str | torch.device = "cpu", *,
                        cache_dir: str | os.PathLike | None = None, text_cache_dir: str | os.PathLike | None = None,
                        weights_only: bool = True) -> HOIPipeline:
        """Load a ``HOIDiffusionModule`` checkpoint written by ``mamihoi fit`` (or ``Trainer.fit``).

        Raises :class:`~mamihoi.lightning._cli_support.CheckpointError` (one line) for a missing or unreadable
        file, a checkpoint of something else, or weights that do not fit the configuration stored with them.
        """
        from mamihoi.lightning import HOIDiffusionModule
        from mamihoi.lightning._cli_support import CheckpointError, read_checkpoint

        file = str(Path(path).expanduser())
        settings = _check_checkpoint(read_checkpoint(file, weights_only=weights_only), file)
        try:
            module = HOIDiffusionModule.load_from_checkpoint(file, map_location="cpu", weights_only=weights_only)
        except (RuntimeError, KeyError, TypeError, ValueError) as error:
            reason = (str(error).strip().splitlines() or [type(error).__name__])
            detail = next((line.strip() for line in reason[1:] if line.strip()), reason[0])[:200]
            raise CheckpointError(f"{file}: its weights do not fit the configuration stored with them (from another "
                                  f"configuration?): {detail}") from None
        return cls(module, settings, device=device, cache_dir=cache_dir, text_cache_dir=text_cache_dir,
                   checkpoint=file)

    # ------------------------------------------------------------------------------------------------ inputs
    def load_object(self, source: Any, *, scale: float | None = None) -> GenerationObject:
        """:func:`mamihoi.pipeline.objects.load_object`, resolving names in the training dataset's objects too."""
        return load_object(source, scale=scale, dataset_root=self.settings.get("root"))

    def _object_start(self, obj: GenerationObject, pose: Pose | None) -> tuple[np.ndarray, np.ndarray]:
        """World rest -> frame-0 rotation ``[3, 3]`` and centre ``[3]`` of the object placed at ``pose``."""
        pose = pose or Pose(0.0, 0.0, 0.0)
        rot = _rot_z(pose.yaw or 0.0)
        return rot, rot @ obj.vertices.mean(0) + np.array([pose.x, pose.y, pose.z])

    def _body_start(self, obj: GenerationObject, obj_rot: np.ndarray, obj_com: np.ndarray, start: Pose | None,
                    path_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
        """Frame-0 joints and joint rotations of the body, and the start used (``inputs.json``'s ``start`` and
        ``start_rule``): ``start``, or :func:`~mamihoi.pipeline.start.default_start` from the object's path."""
        if start is None:
            vertices = obj.vertices @ obj_rot.T + (obj_com - obj_rot @ obj.vertices.mean(0))
            start, rule = default_start(vertices, obj_com, obj_rot, path_xy)
        elif start.yaw is None:
            to_object = obj_com[:2] - np.array([start.x, start.y])
            start, rule = Pose(start.x, start.y, math.degrees(math.atan2(to_object[1], to_object[0]))), "given_position"
        else:
            rule = "given"
        joints, joint_rot = standing_pose(start.x, start.y, start.yaw)
        return joints, joint_rot, {"start": start.to_dict(), "start_rule": RULES[rule]}

    # ---------------------------------------------------------------------------------------------- sampling
    def __call__(
        self,
        text: str | Sequence[str],
        object: Any = None,  # noqa: A002 (the issue's name)
        *,
        object_pose: Any = None,
        waypoints: Any = None,
        num_frames: int | None = None,
        overlap: int = DEFAULT_OVERLAP,
        start: Any = None,
        sampler: str = DEFAULT_SAMPLER,
        steps: int | None = None,
        guidance: float = 1.0,
        seed: int | Sequence[int] = 0,
        num_samples: int | None = None,
        object_scale: float | None = None,
    ) -> HOIResult:
        """Generate one sample per (prompt, seed).

        Args:
            text: a prompt or a list of prompts.
            object: a mesh file, a library object name, a mesh or a :class:`GenerationObject`; None with a
                previous result as ``start`` keeps that result's object.
            object_pose: the object's frame-0 placement ``(x, y[, yaw_degrees])`` or ``{"position", "yaw"}``, its
                footprint centre on the floor (default the origin); with a previous result, where it left it.
            waypoints: ``[(frame, x, y), ...]`` or a ``.json`` / ``.csv`` file: the object centre's x, y at those
                frames (see :mod:`mamihoi.pipeline.inputs`); the object ends at the last one, set down.
            num_frames: valid frames (30 fps); default the model's window. Longer: windows that overlap by
                ``overlap`` frames (:mod:`mamihoi.pipeline.long`), each conditioned on the waypoints inside it.
            overlap: frames shared by consecutive windows of a long sequence (paper: 10 of 120).
            start: the body's frame-0 ``(x, y[, heading_degrees])`` (without a heading: facing the object) or a
                previous :class:`HOIResult` to continue from its last frame (one sample, or one per sample of this
                call). Default: behind the object on the line of the path's first leg, facing along it
                (:func:`~mamihoi.pipeline.start.default_start`); ``inputs.json`` records the start used.
            sampler: ``"dpmpp"``, ``"ddim"`` or ``"ddpm"``. steps: denoising steps (None: the sampler's default).
            guidance: classifier-free guidance scale (1: off; needs a model trained with condition dropout).
            seed: one seed (with ``num_samples``: seeds ``seed, seed + 1, ...``) or a list of seeds.
            num_samples: samples per prompt (default 1, or the number of seeds given).
            object_scale: factor of the mesh's unit to metres (None: :func:`~mamihoi.pipeline.objects.guess_unit`,
                with a warning naming ``object_scale`` whenever it is a guess).
        """
        from mamihoi.diffusion import DEFAULT_STEPS, DiffusionSampler
        from mamihoi.diffusion.schedule import SAMPLERS

        prompts = check_text(text)
        seeds = self._seeds(seed, num_samples)
        if sampler not in SAMPLERS:
            raise ValueError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")
        num_frames = self.window if num_frames is None else num_frames
        if not isinstance(num_frames, (int, np.integer)) or num_frames < 2:
            raise ValueError(f"num_frames must be a whole number >= 2, got {num_frames!r}")
        if num_frames > self.window and not (isinstance(overlap, (int, np.integer)) and 1 <= overlap < self.window):
            raise ValueError(f"overlap must be a whole number in 1..{self.window - 1} (the model's window is "
                             f"{self.window} frames), got {overlap!r}")
        previous = start if isinstance(start, HOIResult) else None
        if object is None and previous is None:
            raise ValueError("object is missing: give a mesh file (.obj, .ply, .glb) or a library object name")
        obj = previous.objects[0] if object is None else self.load_object(object, scale=object_scale)
        requests, starts = self._requests(prompts, seeds, obj, parse_pose(object_pose), read_waypoints(waypoints),
                                          int(num_frames), previous, None if previous else parse_pose(start, "start"))
        steps = DEFAULT_STEPS[sampler] if steps is None else steps  # recorded as used, never null
        settings = {"sampler": sampler, "steps": steps, "guidance": guidance}
        diffusion = DiffusionSampler(sampler=sampler, steps=steps, guidance_scale=guidance,
                                     num_train_timesteps=self.module.objective.num_train_timesteps)
        bps, sdf = self.data_options["bps"], self.data_options["sdf"]
        assets = object_assets(obj, self.cache_dir, bps_target=bps.target, surface_samples=bps.surface_samples,
                               sdf_grid_dim=sdf.grid_dim)
        library = ObjectLibrary([obj.name], [obj.mesh], [assets.sdf])
        embedding = self.text_encoder.encode(prompts)
        rows = [p for p in range(len(prompts)) for _ in seeds]
        all_seeds = [s for _ in prompts for s in seeds]
        names = sample_names(prompts, seeds, obj.name)
        if num_frames > self.window:
            output = self.sample_long(requests, library, [assets.bps_points], embedding[rows], all_seeds, diffusion,
                                      names=names, overlap=int(overlap))
        else:
            output = self.sample_window(requests, library, [assets.bps_points], embedding[rows], all_seeds,
                                        diffusion, names=names)
        inputs = [{"name": n, "text": r.text, "seed": s, "object": obj.describe(), "num_frames": int(num_frames),
                   "object_pose": object_pose and parse_pose(object_pose).to_dict(), **used,
                   "waypoints": [[int(f), float(x), float(y)] for f, (x, y) in zip(r.waypoint_frames, r.waypoint_xy)],
                   "end": r.end_com.tolist(), **settings, "checkpoint": self.checkpoint,
                   **({"overlap": int(overlap)} if num_frames > self.window else {})}
                  for n, r, s, used in zip(names, requests, all_seeds, starts)]
        return HOIResult(motion=output["prediction"], arrays=result_arrays(output), inputs=inputs,
                         objects=[obj] * len(requests), sample=output["sample"])

    @staticmethod
    def _seeds(seed: int | Sequence[int], num_samples: int | None) -> list[int]:
        if isinstance(seed, (int, np.integer)):
            count = 1 if num_samples is None else num_samples
            if count < 1:
                raise ValueError(f"num_samples must be >= 1, got {num_samples}")
            return [int(seed) + i for i in range(count)]
        seeds = [int(s) for s in seed]
        if not seeds or (num_samples is not None and num_samples != len(seeds)):
            raise ValueError(f"seed: got {len(seeds)} seeds for num_samples={num_samples}; give one seed per sample")
        return seeds

    def _requests(self, prompts: list[str], seeds: list[int], obj: GenerationObject, pose: Pose | None,
                  waypoints: np.ndarray, num_frames: int, previous: HOIResult | None,
                  start: Pose | None) -> tuple[list[WindowRequest], list[dict[str, Any]]]:
        count = len(prompts) * len(seeds)
        if previous is not None and len(previous) not in (1, count):
            raise ValueError(f"start: the previous result has {len(previous)} samples; continue from one or from "
                             f"{count} (one per prompt and seed)")
        requests, starts = [], []
        for i in range(count):
            if previous is not None:
                state = previous.last_state(i if len(previous) == count else 0)
                obj_rot, obj_com = ((state["object_rot"], state["object_com"]) if pose is None
                                    else self._object_start(obj, pose))
            else:
                obj_rot, obj_com = self._object_start(obj, pose)
            frames, xy = check_waypoints(waypoints, num_frames, obj_com[:2]) if i == 0 or previous else (frames, xy)
            end_xy = xy[-1] if len(xy) else obj_com[:2]
            if previous is not None:
                joints, joint_rot, rest = state["joints"], state["joint_rot"], state["rest_offsets"]
                starts.append({"start": "previous result"})
            else:
                joints, joint_rot, used = self._body_start(obj, obj_rot, obj_com, start, xy)
                rest = _default_rest_offsets()
                starts.append(used)
            inner = frames < num_frames - 1
            requests.append(WindowRequest(
                text=prompts[i // len(seeds)], object_index=0, joints0=joints, joint_rot0=joint_rot,
                object_com0=obj_com, object_rot0=obj_rot, waypoint_frames=frames[inner], waypoint_xy=xy[inner],
                end_com=np.array([end_xy[0], end_xy[1], obj_com[2]]), num_frames=num_frames, rest_offsets=rest))
        return requests, starts

    def sample_window(self, requests: Sequence[WindowRequest], library: ObjectLibrary,
                      bps_points: Sequence[np.ndarray], text_embedding: torch.Tensor, seeds: Sequence[int],
                      sampler, *, names: Sequence[str] | None = None) -> dict[str, Any]:
        """Sample one window per request (``num_frames`` <= the window): the ``predict_step``-like output
        (``prediction`` HOIMotion and raw ``sample`` on the CPU, the ``batch`` metadata, ``sampler``, ``seed``)."""
        from mamihoi.format.batch import batch_to

        module = self.module
        batch = window_batch(requests, library, bps_points, self.representation, text_embedding,
                             window=self.window, basis=self.basis,
                             heading=self.heading, names=names)
        device_batch = batch_to(batch, self.device)
        generators = [torch.Generator().manual_seed(int(s)) for s in seeds]
        x0 = module.sample(device_batch, sampler, stage="predict", guided=True, generator=generators).detach()
        prediction = module.representation.decode(x0, device_batch).to("cpu")
        meta = {k: v for k, v in batch.items() if k not in ("motion", "bps", "text_embedding", "object_points")}
        meta["waypoints"] = self.representation.denormalise(batch["waypoints"]) * batch["waypoint_mask"]
        return {"prediction": prediction.detach(), "sample": x0.cpu(), "batch": meta,
                "sampler": {**sampler.options.as_dict(), "guidance": list(module.guidance)}, "seed": list(seeds)}

    def window_sampler(self, sampler, seeds: Sequence[int]):
        """The window sampler of a long sequence (:func:`~mamihoi.diffusion.long_sequence.module_window_sampler`):
        the module's sampling with guidance, each sample drawing every window's noise from one generator seeded by
        its seed (so a sample does not depend on its batch)."""
        from mamihoi.diffusion.long_sequence import module_window_sampler

        generators = [torch.Generator().manual_seed(int(s)) for s in seeds]
        return module_window_sampler(self.module, sampler, stage="predict", guided=True, generator=generators)

    def sample_long(self, requests: Sequence[WindowRequest], library: ObjectLibrary,
                    bps_points: Sequence[np.ndarray], text_embedding: torch.Tensor, seeds: Sequence[int], sampler,
                    *, names: Sequence[str], overlap: int = DEFAULT_OVERLAP) -> dict[str, Any]:
        """Sample requests longer than the window with :func:`~mamihoi.diffusion.long_sequence.sample_long_sequence`
        (crossfaded seams): the output of :meth:`sample_window`, world frame (``sample`` None)."""
        from mamihoi.diffusion.long_sequence import sample_long_sequence

        inputs = long_inputs(requests, library, text_embedding)
        sequence = sample_long_sequence(self.window_sampler(sampler, seeds), inputs,
                                        PosedBPS(library, bps_points, self.basis), window=self.window,
                                        overlap=overlap, representation=self.module.representation,
                                        heading=self.heading, device=self.device)
        options = {**sampler.options.as_dict(), "guidance": list(self.module.guidance), "overlap": overlap, "crossfade": True}
        return long_output(sequence, inputs, requests, library, names, options, seeds)


def _default_rest_offsets() -> np.ndarray:
    from mamihoi.body import DEFAULT_REST_OFFSETS

    return DEFAULT_REST_OFFSETS.numpy().astype(np.float64)
