"""The typed option groups of :class:`~mamihoi.lightning.HOIDiffusionModule`, each declared once: ``objective=``
(:class:`~mamihoi.diffusion.ObjectiveOptions`, beside the loss), ``guidance=``
(:class:`~mamihoi.diffusion.GuidanceOptions`, beside the guidance) and ``evaluation=`` (:class:`EvaluationOptions`,
here). jsonargparse builds them from YAML directly (``model.objective.fk_weight: 0.5``). The denoiser, the samplers,
the optimiser factories, ``init_from_baseline`` and ``train_only_adapters`` stay flat keywords of the module.

The flat constructor keywords of earlier releases (``fk_weight``, ``release_guidance``, ``sample_seed``...) are
translated by :func:`groups_from_flat`, in one place; :data:`FLAT_NAMES` says where each one went, and
:func:`upgrade_hparams` reads either form of a checkpoint's ``hyper_parameters``.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any, Literal

from mamihoi._options import flat_message as shared_flat_message
from mamihoi._options import apply_flat, options_from, refuse_mixed
from mamihoi.diffusion.guidance import GuidanceOptions
from mamihoi.diffusion.objective import ObjectiveOptions
from mamihoi.format.protocol import WAYPOINT_FRAMES
from mamihoi.lightning._support import upgrade_denoiser_config

__all__ = [
    "EvaluationOptions", "FLAT_NAMES", "GROUPS", "MetricProtocol", "as_group", "flat_message", "group_dicts",
    "groups_from_flat", "is_flat", "resolve_groups", "upgrade_hparams",
]

MetricProtocol = Literal["paper", "reference"]


@dataclass(frozen=True)
class EvaluationOptions:
    """When and how samples are drawn and scored (validation, test, predict).

    Attributes:
        sample_every_n_epochs: validation sampling period in epochs (0: never). Those epochs sample and score
            validation windows.
        val_sample_batches: validation batches sampled (per process). When it is time to.
        sample_seed: seed of sampling noise and training steps. Combined with stage, batch index and rank.
        sampling_progress: per-step progress bar in predict.
        metric_protocol: paper or reference (see HOIMetrics). ``"paper"``: hand points within 4 mm, summed
            penetration; ``"reference"``: the released code's joint-based contact and mean penetration, with
            D_hand from the closer middle-finger joint on the ground-truth contact frames (the module has no body
            vertices for the MaMi-HOI release's whole-body minimum; the CHOIS release computes this one).
        waypoint_frames: frames of the xy waypoints (Txy). :data:`mamihoi.format.protocol.WAYPOINT_FRAMES`; the
            CLI links it to ``data.windows.waypoint_frames``.
    """

    sample_every_n_epochs: int = 5
    val_sample_batches: int = 1
    sample_seed: int = 0
    sampling_progress: bool = True
    metric_protocol: MetricProtocol = "paper"
    waypoint_frames: tuple[int, ...] = WAYPOINT_FRAMES

    def __post_init__(self) -> None:
        object.__setattr__(self, "waypoint_frames", tuple(int(f) for f in self.waypoint_frames))
        for name in ("sample_every_n_epochs", "val_sample_batches"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.metric_protocol not in ("paper", "reference"):
            raise ValueError(f"metric_protocol must be 'paper' or 'reference', got {self.metric_protocol!r}")


#: group keyword of HOIDiffusionModule -> its dataclass
GROUPS: dict[str, type] = {"objective": ObjectiveOptions, "guidance": GuidanceOptions,
                           "evaluation": EvaluationOptions}

#: each flat constructor keyword of earlier releases -> (group, field)
FLAT_NAMES: dict[str, tuple[str, str]] = {
    **{f.name: ("objective", f.name) for f in fields(ObjectiveOptions)},
    "guidance": ("guidance", "names"), "release_guidance": ("guidance", "release"),
    "guidance_step_size": ("guidance", "step_size"), "guidance_iterations": ("guidance", "iterations"),
    "inpaint_conditions": ("guidance", "inpaint_conditions"),
    **{f.name: ("evaluation", f.name) for f in fields(EvaluationOptions)},
}


def _flat_guidance(value: Any) -> bool:
    """Whether a ``guidance`` value is the earlier flat list of names (None, a list or tuple), not the group."""
    return value is None or isinstance(value, (list, tuple))


def as_group(name: str, value: Any) -> Any:
    """``value`` as the dataclass of group ``name``: itself, or a mapping of its fields (a stored checkpoint's)."""
    return options_from(GROUPS[name], value, name)


def groups_from_flat(flat: Mapping[str, Any], base: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Apply flat keywords of earlier releases (``fk_weight=0.2, guidance=["hand_contact"]``) onto the groups.

    ``base``: the groups to start from (name -> dataclass or mapping; missing ones are the defaults). ``guidance``
    None means no guidance names. Raises ``TypeError`` for an unknown keyword.
    """
    if "guidance" in flat and flat["guidance"] is None:
        flat = {**flat, "guidance": ()}
    return apply_flat("HOIDiffusionModule", flat, FLAT_NAMES, GROUPS, base, where="mamihoi.lightning.options")


def flat_message(flat: Mapping[str, Any]) -> str:
    """The deprecation message of flat keywords: ``HOIDiffusionModule(fk_weight=...) is deprecated: use
    objective=ObjectiveOptions(fk_weight=...)``, one clause per keyword."""
    return shared_flat_message("HOIDiffusionModule", list(flat), FLAT_NAMES, GROUPS)


def resolve_groups(given: Mapping[str, Any], flat: Mapping[str, Any], defaults: Mapping[str, Any]) -> dict[str, Any]:
    """The module's groups from its group keywords ``given`` and flat keywords of earlier releases ``flat``.

    ``defaults``: the constructor's default group objects; a group that is not its default object counts as
    given, and giving a flat keyword with its group is a one-line ``ValueError``. Flat keywords warn
    (``DeprecationWarning``, naming the new place). A list (or None) as ``guidance`` is the earlier flat keyword.
    """
    given, flat = dict(given), dict(flat)
    if _flat_guidance(given.get("guidance")):
        if given["guidance"] is not None:
            flat["guidance"] = given["guidance"]
        given["guidance"] = defaults["guidance"]
    if flat:
        refuse_mixed("HOIDiffusionModule", list(flat), given, defaults, FLAT_NAMES, GROUPS)
        groups = groups_from_flat(flat, given)
        warnings.warn(flat_message(flat), DeprecationWarning, stacklevel=3)
        return groups
    return {name: as_group(name, value) for name, value in given.items()}


def group_dicts(groups: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """Plain dicts of the groups (what a checkpoint stores and jsonargparse rebuilds; tuples as lists)."""
    return {name: {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(as_group(name, groups[name])).items()}
            for name in GROUPS}


def is_flat(stored: Mapping[str, Any]) -> bool:
    """Whether stored ``hyper_parameters`` use the flat keywords of earlier releases."""
    return any(key in FLAT_NAMES and key != "guidance" for key in stored) or _flat_guidance(
        stored.get("guidance", {}))


def upgrade_hparams(stored: Mapping[str, Any]) -> dict[str, Any]:
    """A checkpoint's ``hyper_parameters`` (flat, of earlier releases, or grouped) in today's form: flat module
    keywords on the option groups (plain dicts) and a flat ``MaMiHOI`` denoiser config translated.

    The one place that reads stored module settings (``HOIDiffusionModule.load_from_checkpoint``, ``mamihoi
    test --ckpt_path``).
    """
    out = dict(stored)
    if "denoiser" in out:
        out["denoiser"] = upgrade_denoiser_config(out["denoiser"])
    if not is_flat(out):
        return out
    flat = {key: out.pop(key) for key in list(out) if key in FLAT_NAMES and key != "guidance"}
    if _flat_guidance(out.get("guidance", {})):
        flat["guidance"] = out.pop("guidance", None)
    base = {name: out.pop(name) for name in list(out) if name in GROUPS}
    return {**out, **group_dicts(groups_from_flat(flat, base))}
