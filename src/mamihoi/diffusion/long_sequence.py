"""Long sequences from overlapping windows (paper Table 4): N frames from a model trained on W-frame windows.

Windows start every ``W - overlap`` frames; the last one is moved back to end at frame N - 1, so every window is a
full window and no frame is dropped. Window k+1:

1. takes its canonical frame from the generated world pose at its first frame (the first overlap frame), with
   the training rule (:func:`mamihoi.format.canonical.canonical_transform`);
2. is conditioned like a training window: frame 0 in full (object and human), the waypoints of the path that fall
   inside it (object COM, the channels given by the path's mask), the BPS of the object posed at its frame 0;
3. has its first ``overlap`` frames (all 220 channels) *imposed*: window k's frames re-expressed in window k+1's
   canonical frame, inpainted at every denoising step by the sampler (:func:`mamihoi.diffusion.samplers.sample`);
   ``LongSequence.known`` counts them.

Seams. CHOIS (lijiaman/chois_release ``manip/model/transformer_object_motion_cond_diffusion.py``,
``p_sample_loop_sliding_window_w_canonical``) overwrites the overlap frames of x_t with the previous frames at
every step but the last, then crossfades (``interpolate_transition``) from the previous frames into the last
step's output over the overlap. With ``crossfade=True`` (the default) we do the same: the window sampler inpaints
the imposed frames at every step but leaves the last step's x0 to the model (``impose_last_step=False`` of
:func:`mamihoi.diffusion.samplers.sample`), and :func:`~mamihoi.diffusion.seams.crossfade_world` blends the imposed
frames from window k's world frames (first imposed frame) to window k+1's own (last imposed frame), so the frames
after the overlap continue the frames before them. ``crossfade=False`` keeps window k's frames on the overlap
(the imposed entries of x0 set at every step, including the last).

``sample_window(batch, imposed, imposed_mask, window_index) -> x0`` samples one window batch (a
:class:`~mamihoi.format.batch.HOIBatch`-like dict whose ``motion`` is a zero placeholder giving the shape);
:func:`module_window_sampler` builds it from a ``HOIDiffusionModule``, which may also be passed directly.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol

import torch
from torch import Tensor

from mamihoi.body.rotations import matrix_to_rot6d, rot6d_to_matrix
from mamihoi.format.batch import HOIMotion
from mamihoi.format.canonical import canonical_transform, from_canonical, to_canonical
from mamihoi.format.protocol import WAYPOINT_FRAMES
from mamihoi.format.representation import (
    CONTACTS, FEATURE_DIM, HUMAN, JOINT_POS, JOINT_ROT6D, OBJ_COM, OBJ_ROT, OBJECT, Representation,
    project_to_rotation, unpack_features,
)
from mamihoi.diffusion._renamed import renamed_keywords
from mamihoi.diffusion.seams import SeamSpeed, crossfade_world, seam_speed_ratio

__all__ = [
    "WindowSampler", "LongSequenceInputs", "LongSequence", "SeamSpeed", "plan_windows", "default_waypoint_mask",
    "world_to_window", "window_to_world", "module_window_sampler", "sample_long_sequence", "inputs_from_dataset",
    "seam_speed_ratio", "crossfade_world",
]

WindowSampler = Callable[[dict, Tensor, Tensor, int], Tensor]


class _BPS(Protocol):
    def bps(self, object_index: Tensor, scale: Tensor, rot: Tensor, centre: Tensor) -> Tensor: ...


@dataclass
class LongSequenceInputs:
    """World-frame start state, waypoint path and per-sequence conditions of B long sequences (metres, z up).

    Attributes:
        joints0: ``[B, 24, 3]`` frame-0 joints. joint_rot0: ``[B, 22, 3, 3]`` frame-0 global joint rotations.
        object_com0: ``[B, 3]`` frame-0 object centre. object_rot0: ``[B, 3, 3]`` frame-0 object rotation,
            rest -> world.
        waypoints: ``[B, N, 3]`` object-COM path; read only where ``waypoint_mask`` is True (any value elsewhere).
        waypoint_mask: ``[B, N, 3]`` bool, which coordinates of which frames are given (see
            :func:`default_waypoint_mask`); x and y must be given together (the canonical frame turns them).
        text_embedding: ``[B, D]`` (every window) or ``[B, K, D]`` (one per window).
        rest_offsets: ``[B, 24, 3]``. trans2joint: ``[B, 3]`` subject's ``trans - root joint`` (canonical frame).
        object_index: ``[B]`` long (the BPS geometry's objects). object_scale: ``[B]``.
        object_points: ``[B, P, 3]`` surface sample in the object's frame (guidance, see ``HOIBatch``).
    """

    joints0: Tensor
    joint_rot0: Tensor
    object_com0: Tensor
    object_rot0: Tensor
    waypoints: Tensor
    waypoint_mask: Tensor
    text_embedding: Tensor
    rest_offsets: Tensor
    trans2joint: Tensor
    object_index: Tensor
    object_scale: Tensor
    object_points: Tensor

    def shape(self) -> tuple[int, int]:
        """``(B, N)`` after checking every field's shape (ValueError naming the field otherwise)."""
        if self.waypoints.dim() != 3:
            raise ValueError(f"LongSequenceInputs.waypoints: expected [B, N, 3], got {list(self.waypoints.shape)}")
        B, N = self.waypoints.shape[:2]
        want = {"joints0": (B, 24, 3), "joint_rot0": (B, 22, 3, 3), "object_com0": (B, 3),
                "object_rot0": (B, 3, 3), "waypoints": (B, N, 3), "waypoint_mask": (B, N, 3),
                "rest_offsets": (B, 24, 3), "trans2joint": (B, 3), "object_index": (B,), "object_scale": (B,)}
        for name, shape in want.items():
            if tuple(getattr(self, name).shape) != shape:
                raise ValueError(f"LongSequenceInputs.{name}: expected shape {list(shape)} (B, N from waypoints "
                                 f"[B, N, 3]), got {list(getattr(self, name).shape)}")
        if self.waypoint_mask.dtype != torch.bool:
            raise TypeError(f"LongSequenceInputs.waypoint_mask: expected a bool tensor, got {self.waypoint_mask.dtype}")
        if bool((self.waypoint_mask[..., 0] != self.waypoint_mask[..., 1]).any()):
            raise ValueError("LongSequenceInputs.waypoint_mask: x and y must be given together (the canonical frame "
                             "of each window rotates them into each other)")
        if self.text_embedding.dim() not in (2, 3) or self.text_embedding.shape[0] != B:
            raise ValueError(f"LongSequenceInputs.text_embedding: expected [{B}, D] or [{B}, K, D], "
                             f"got {list(self.text_embedding.shape)}")
        if self.object_points.dim() != 3 or self.object_points.shape[0] != B:
            raise ValueError(f"LongSequenceInputs.object_points: expected [{B}, P, 3], "
                             f"got {list(self.object_points.shape)}")
        return B, N


@dataclass
class LongSequence:
    """The result of :func:`sample_long_sequence`.

    Attributes:
        motion: ``[B, N]`` world-frame motion.
        starts: first frame of each window.
        known: number of imposed frames (inpainted, the overlap) at the start of each window (0 for the first).
        canon_rot: ``[B, K, 3, 3]`` each window's world -> canonical rotation.
        canon_trans: ``[B, K, 3]`` each window's world -> canonical translation.
        window_samples: each window's normalised sample ``[B, W, 220]``.
    """

    motion: HOIMotion
    starts: tuple[int, ...]
    known: tuple[int, ...]
    canon_rot: Tensor
    canon_trans: Tensor
    window_samples: list[Tensor]

    @property
    def seams(self) -> tuple[int, ...]:
        """The last imposed frame f of each window after the first: (f, f + 1) is where generated frames begin."""
        return tuple(s + n - 1 for s, n in zip(self.starts[1:], self.known[1:]))


def plan_windows(num_frames: int, window: int, overlap: int) -> tuple[list[int], list[int]]:
    """Window starts and imposed-frame counts: ``[0, s, 2 s, ..., N - W]`` with ``s = W - overlap``.

    One window when ``N <= W`` (padded when shorter). The last window starts at ``N - W``, so its imposed prefix is
    every frame already generated (``>= overlap``). Window count: ``1 + ceil((N - W) / (W - overlap))``.
    """
    if not isinstance(num_frames, int) or num_frames < 1:
        raise ValueError(f"num_frames must be an integer >= 1, got {num_frames!r}")
    if not isinstance(window, int) or window < 2:
        raise ValueError(f"window must be an integer >= 2, got {window!r}")
    if not isinstance(overlap, int) or not 1 <= overlap < window:
        raise ValueError(f"overlap must be an integer in [1, window={window}), got {overlap!r}")
    if num_frames <= window:
        return [0], [0]
    stride = window - overlap
    count = 1 + -(-(num_frames - window) // stride)
    starts = [k * stride for k in range(count - 1)] + [num_frames - window]
    imposed = [0] + [starts[k - 1] + window - starts[k] for k in range(1, count)]
    return starts, imposed


def default_waypoint_mask(num_frames: int, window: int, overlap: int,
                          waypoint_frames: Sequence[int] = WAYPOINT_FRAMES) -> Tensor:
    """``[N, 3]`` bool: the training pattern on the grid of windows ``s = 0, W - overlap, ...``: COM x, y at
    window frames ``waypoint_frames`` and x, y, z at each window's last frame (clipped to the sequence).

    The last, moved-back window of :func:`plan_windows` thus sees the grid's waypoints after the frames it knows
    (the pattern continues every ``W - overlap`` frames) and the sequence's last frame in x, y, z. The default
    ``waypoint_frames`` are the protocol's (:data:`mamihoi.format.protocol.WAYPOINT_FRAMES`).
    """
    starts, _ = plan_windows(num_frames, window, overlap)
    mask = torch.zeros(num_frames, 3, dtype=torch.bool)
    for s in range(0, len(starts) * (window - overlap), window - overlap):
        frames = torch.tensor([s + f for f in waypoint_frames if s + f < min(s + window, num_frames) - 1],
                              dtype=torch.long)
        mask[frames, :2] = True
        mask[min(s + window, num_frames) - 1] = True
    return mask


def _rows_2x2(rot: Tensor, six: Tensor) -> Tensor:
    """Rows 0, 1 of ``rot @ G`` for a z rotation ``rot [B, 3, 3]`` and 6D rows of G ``[B, T, J, 6]``."""
    rows = six.reshape(*six.shape[:-1], 2, 3)
    return torch.einsum("bij,btkjc->btkic", rot[:, :2, :2].to(six.dtype), rows).reshape(six.shape)


def world_to_window(world: dict[str, Tensor], canon_rot: Tensor, canon_trans: Tensor, obj_rot_ref: Tensor) -> Tensor:
    """Raw 220-d canonical frames ``[B, T, 220]`` of world frames (as :func:`mamihoi.data.windows.gather_windows`).

    ``world``: ``joints [B,T,24,3]``, ``rot6d [B,T,22,6]``, ``com [B,T,3]``, ``obj_rot [B,T,3,3]`` (rest -> world),
    ``contacts [B,T,4]``; ``obj_rot_ref [B,3,3]``: the canonical object rotation the rotation channels are
    relative to (the window's frame 0).
    """
    B, T = world["com"].shape[:2]
    rot = canon_rot.to(world["com"].dtype)
    obj = torch.einsum("bij,btjk->btik", rot, world["obj_rot"])
    rel = obj @ obj_rot_ref.to(obj.dtype).transpose(1, 2)[:, None]
    raw = world["com"].new_empty(B, T, FEATURE_DIM)
    raw[..., OBJ_COM] = to_canonical(world["com"], rot, canon_trans)
    raw[..., OBJ_ROT] = rel.flatten(2)
    raw[..., JOINT_POS] = to_canonical(world["joints"], rot, canon_trans).flatten(2)
    raw[..., JOINT_ROT6D] = _rows_2x2(rot, world["rot6d"]).flatten(2)
    raw[..., CONTACTS] = world["contacts"]
    return raw


def window_to_world(raw: Tensor, canon_rot: Tensor, canon_trans: Tensor, obj_rot_ref: Tensor) -> dict[str, Tensor]:
    """Inverse of :func:`world_to_window` on raw frames ``[B, T, 220]``; the relative object rotation is first
    projected to the nearest rotation (as :meth:`~mamihoi.format.representation.Representation.decode` does)."""
    parts = unpack_features(raw)
    rot = canon_rot.to(raw.dtype)
    rel = project_to_rotation(parts["object_rot_rel"])
    obj = torch.einsum("bji,btjk->btik", rot, rel @ obj_rot_ref.to(raw.dtype)[:, None])
    return {"com": from_canonical(parts["object_com"], rot, canon_trans), "obj_rot": obj,
            "joints": from_canonical(parts["joints"], rot, canon_trans),
            "rot6d": _rows_2x2(rot.transpose(1, 2), parts["joint_rot6d"]), "contacts": parts["contacts"]}


class _WithImposed:
    """A ``DiffusionSampler`` stand-in that adds imposed entries to whatever the caller passes (its own options)."""

    def __init__(self, base: Any, imposed: Tensor, imposed_mask: Tensor, impose_last: bool = True) -> None:
        self.base, self.imposed, self.imposed_mask, self.impose_last = base, imposed, imposed_mask, impose_last
        self.options = base.options

    def __call__(self, model: Any, conditions: Any, shape: Sequence[int], **kwargs: Any) -> Tensor:
        if bool(self.imposed_mask.any()):
            mask = self.imposed_mask.to(conditions["mask"].device)
            imposed = self.imposed.to(mask.device)
            if kwargs.get("waypoints") is not None:  # the module's own inpainted waypoints (inpaint_conditions)
                imposed = torch.where(mask, imposed, kwargs["waypoints"])
                mask = mask | kwargs["waypoint_mask"]
            kwargs["waypoints"], kwargs["waypoint_mask"] = imposed, mask
            if not self.impose_last:
                kwargs["impose_last_step"] = False
        return self.base(model, conditions, shape, **kwargs)


@renamed_keywords("module_window_sampler", impose_known_last_step="impose_last_step")
def module_window_sampler(module: Any, sampler: Any = None, *, stage: str = "predict", guided: bool = True,
                          impose_last_step: bool = False,
                          generator: torch.Generator | Sequence[torch.Generator] | None = None) -> WindowSampler:
    """A window sampler from a ``HOIDiffusionModule``: ``module.sample`` with ``sampler`` (default the module's
    ``predict_sampler``) and its guidance when ``guided``.

    ``impose_last_step``: also set the imposed frames on the last step's x0 (False, the default, leaves them
    to the model for :func:`sample_long_sequence`'s crossfade; True for ``crossfade=False``; earlier name
    ``impose_known_last_step``, deprecated). ``generator``: one (or one per sample) drawn from window after window;
    default a fresh one seeded by ``(stage, window index)``.
    """
    base = module.predict_sampler if sampler is None else sampler

    def sample_window(batch: dict, imposed: Tensor, imposed_mask: Tensor, index: int) -> Tensor:
        return module.sample(batch, _WithImposed(base, imposed, imposed_mask, impose_last_step), batch_idx=index,
                             stage=stage, guided=guided, generator=generator)

    return sample_window


def _is_module(obj: Any) -> bool:
    return all(hasattr(obj, name) for name in ("sample", "predict_sampler", "representation"))


def sample_long_sequence(
    sample_window: WindowSampler | Any,
    inputs: LongSequenceInputs,
    geometry: _BPS,
    *,
    window: int,
    overlap: int = 10,
    representation: Representation | None = None,
    heading: Literal["root_x", "left_hip"] = "root_x",
    device: torch.device | str | None = None,
    crossfade: bool = True,
) -> LongSequence:
    """Generate ``N = inputs.waypoints.shape[1]`` frames window after window (see the module docstring).

    Args:
        sample_window: ``(batch, imposed [B,W,220], imposed_mask [B,W,220] bool, window_index) -> x0 [B,W,220]``
            (normalised), or a ``HOIDiffusionModule`` (its predict sampler, guidance and statistics).
        inputs: start state, path and conditions, world frame.
        geometry: ``geometry.bps(object_index, scale, rot [B,3,3], centre [B,3]) -> [B, n, 3]``, the BPS of the
            objects posed in a window's canonical frame (``mamihoi.data.dataset.WindowGeometry``).
        window: frames per window W (the model's). overlap: imposed frames shared by consecutive windows (paper:
            10 of 120).
        representation: the model's normalisation (default: the module's).
        heading: canonical heading rule of the training windows.
        device: where the windows are built (default: the module's, else the inputs').
        crossfade: blend each window's imposed frames from the previous window's values into its own (see the
            module docstring; a module is then sampled with ``impose_last_step=False``); False keeps the
            previous window's frames there.

    Returns:
        :class:`LongSequence` with the ``[B, N]`` world-frame motion.
    """
    if _is_module(sample_window):
        representation = sample_window.representation if representation is None else representation
        device = sample_window.device if device is None else device
        sample_window = module_window_sampler(sample_window, impose_last_step=not crossfade)
    if representation is None:
        raise ValueError("representation is required when sample_window is a plain callable (the model's "
                         "normalisation statistics)")
    B, N = inputs.shape()
    starts, imposed = plan_windows(N, window, overlap)
    K = len(starts)
    if inputs.text_embedding.dim() == 3 and inputs.text_embedding.shape[1] != K:
        raise ValueError(f"text_embedding: [B, K, D] needs K = {K} windows for N={N}, window={window}, "
                         f"overlap={overlap}, got K={inputs.text_embedding.shape[1]}")
    device = torch.device(device) if device is not None else inputs.waypoints.device
    f32 = {"device": device, "dtype": torch.float32}
    path = torch.where(inputs.waypoint_mask, inputs.waypoints, 0.0).to(**f32)
    path_mask = inputs.waypoint_mask.to(device)
    world = {"joints": torch.zeros(B, N, 24, 3, **f32), "rot6d": torch.zeros(B, N, 22, 6, **f32),
             "com": torch.zeros(B, N, 3, **f32), "obj_rot": torch.zeros(B, N, 3, 3, **f32),
             "contacts": torch.zeros(B, N, 4, **f32)}
    world["joints"][:, 0], world["com"][:, 0] = inputs.joints0.to(**f32), inputs.object_com0.to(**f32)
    world["rot6d"][:, 0] = matrix_to_rot6d(inputs.joint_rot0.to(**f32))
    world["obj_rot"][:, 0] = inputs.object_rot0.to(**f32)
    trans2joint = inputs.trans2joint.to(**f32)
    frame = torch.arange(window, device=device)
    rots, transes, samples = [], [], []
    for k, (s, n_imposed) in enumerate(zip(starts, imposed)):
        length = min(window, N - s)
        rot, trans = canonical_transform(world["joints"][:, s], world["rot6d"][:, s, 0], trans2joint,
                                         heading=heading)
        ref = rot @ world["obj_rot"][:, s]
        have = max(n_imposed, 1)  # frame 0 is always given (the start state, or the previous window's)
        raw = torch.zeros(B, window, FEATURE_DIM, **f32)
        raw[:, :have] = world_to_window({key: v[:, s:s + have] for key, v in world.items()}, rot, trans, ref)
        given = torch.zeros(B, window, 3, dtype=torch.bool, device=device)
        given[:, have:length] = path_mask[:, s + have:s + length]
        raw[:, :length, OBJ_COM] = torch.where(given[:, :length], to_canonical(path[:, s:s + length], rot, trans),
                                               raw[:, :length, OBJ_COM])
        given_mask = torch.zeros(B, window, FEATURE_DIM, dtype=torch.bool, device=device)
        given_mask[:, 0, OBJECT] = given_mask[:, 0, HUMAN] = True
        given_mask[:, :, OBJ_COM] |= given
        normalised = representation.normalise(raw)
        imposed_mask = (frame < n_imposed)[None, :, None].expand(B, window, FEATURE_DIM)
        centre = to_canonical(world["com"][:, s], rot, trans)
        mask = (frame < length)[None].expand(B, window)
        text = inputs.text_embedding if inputs.text_embedding.dim() == 2 else inputs.text_embedding[:, k]
        batch = {
            "motion": torch.zeros(B, window, FEATURE_DIM, **f32),
            "waypoints": torch.where(given_mask, normalised, 0.0), "waypoint_mask": given_mask, "mask": mask, "lengths": torch.full((B,), length, device=device),
            "bps": geometry.bps(inputs.object_index.cpu(), inputs.object_scale.cpu(), ref.cpu(), centre.cpu())
            .to(**f32), "bps_centre": centre, "text_embedding": text.to(**f32),
            "rest_offsets": inputs.rest_offsets.to(**f32), "object_index": inputs.object_index.to(device),
            "object_scale": inputs.object_scale.to(**f32), "object_points": inputs.object_points.to(**f32),
            "obj_rot_ref": ref, "ref_frame": torch.zeros(B, dtype=torch.long, device=device), "canon_rot": rot,
            "canon_trans": trans, "window_start": torch.full((B,), s, device=device),
        }
        x0 = sample_window(batch, torch.where(imposed_mask, normalised, 0.0), imposed_mask.clone(), k)
        if tuple(x0.shape) != (B, window, FEATURE_DIM):
            raise ValueError(f"sample_window must return [{B}, {window}, {FEATURE_DIM}], got {list(x0.shape)}")
        first = 0 if crossfade else n_imposed  # without the crossfade the imposed frames keep window k's values
        new = window_to_world(representation.denormalise(x0[:, first:length].to(**f32)), rot, trans, ref)
        if crossfade and n_imposed:
            head = crossfade_world({key: v[:, s:s + n_imposed] for key, v in world.items()},
                                   {key: v[:, :n_imposed] for key, v in new.items()})
            new = {key: torch.cat([head[key], value[:, n_imposed:]], dim=1) for key, value in new.items()}
        for key, value in new.items():
            world[key][:, s + first:s + length] = value
        rots.append(rot), transes.append(trans), samples.append(x0)
    motion = HOIMotion(joints=world["joints"], joint_rot=rot6d_to_matrix(world["rot6d"]), object_com=world["com"],
                       object_rot=world["obj_rot"], contacts=world["contacts"],
                       mask=torch.ones(B, N, dtype=torch.bool, device=device),
                       object_index=inputs.object_index.to(device), object_scale=inputs.object_scale.to(**f32))
    return LongSequence(motion=motion, starts=tuple(starts), known=tuple(imposed), canon_rot=torch.stack(rots, 1),
                        canon_trans=torch.stack(transes, 1), window_samples=samples)


def inputs_from_dataset(dataset: Any, rows: Sequence[int], num_frames: int | None = None, *,
                        overlap: int = 10) -> tuple[LongSequenceInputs, HOIMotion]:
    """Inputs and world-frame ground truth of windows ``rows`` of a ``HOIWindowDataset``, as long sequences.

    Each sequence starts at its window's first frame and runs ``num_frames`` frames (default: as many as the
    shortest of them has left); the path is the ground-truth object COM under :func:`default_waypoint_mask` with
    the dataset's window and waypoint frames. ``trans2joint`` (x, y) is read back from the window's canonical
    transform (its frame-0 root joint sits at ``-trans2joint`` in x, y under the ``root_x`` heading).
    """
    split, config = dataset.split, dataset.config
    rows_t = torch.as_tensor(list(rows), dtype=torch.long)
    seq, start = split.windows.seq_index[rows_t], split.windows.start[rows_t]
    first = split.frames.seq_offset[seq] + start
    left = split.frames.seq_length[seq] - start
    N = int(left.min()) if num_frames is None else num_frames
    if N > int(left.min()):
        raise ValueError(f"num_frames={N} exceeds the {int(left.min())} frames the shortest sequence has left")
    index = first[:, None] + torch.arange(N)[None]
    store = split.frames
    root = to_canonical(store.joints[first, 0][:, None], split.windows.canon_rot[rows_t],
                        split.windows.canon_trans[rows_t])[:, 0]
    trans2joint = torch.zeros(len(rows_t), 3)
    if config.heading == "root_x":
        trans2joint[:, :2] = -root[:, :2]
    obj, scale = split.object_index[seq], split.object_scale[seq]
    truth = HOIMotion(joints=store.joints[index], joint_rot=rot6d_to_matrix(store.joint_rot6d[index]),
                      object_com=store.object_com[index], object_rot=store.object_rot[index],
                      contacts=store.contacts[index], mask=torch.ones(len(rows_t), N, dtype=torch.bool),
                      object_index=obj, object_scale=scale)
    mask = default_waypoint_mask(N, config.window, overlap, config.waypoint_frames)
    inputs = LongSequenceInputs(
        joints0=truth.joints[:, 0], joint_rot0=truth.joint_rot[:, 0], object_com0=truth.object_com[:, 0],
        object_rot0=truth.object_rot[:, 0], waypoints=truth.object_com,
        waypoint_mask=mask[None].expand(len(rows_t), N, 3).clone(), text_embedding=dataset.text_embedding[seq],
        rest_offsets=split.rest_offsets[seq], trans2joint=trans2joint, object_index=obj, object_scale=scale,
        object_points=dataset.library.object_points(obj, scale))
    return inputs, truth
