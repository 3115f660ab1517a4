"""Diffusion: cosine schedule (x0 prediction) on diffusers schedulers, the training objective with its
auxiliary losses and condition dropout, samplers (DDPM / DDIM / DPM-Solver++) with classifier-free guidance
and inpainting, reconstruction guidance (ours, and the release's), and long sequences from overlapping windows.
"""

from mamihoi.diffusion.conditions import (
    CONDITION_GROUPS,
    CONDITION_KEYS,
    conditions_from_batch,
    drop_conditions,
    null_conditions,
)
from mamihoi.diffusion.guidance import (
    GUIDANCE_NAMES,
    FeetOnFloorGuidance,
    GuidanceOptions,
    HandObjectContactGuidance,
    ObjectAboveFloorGuidance,
    ReconstructionGuidance,
)
from mamihoi.diffusion.long_sequence import (
    LongSequence,
    LongSequenceInputs,
    module_window_sampler,
    sample_long_sequence,
)
from mamihoi.diffusion.objective import DiffusionLoss, DiffusionObjective, ObjectiveOptions
from mamihoi.diffusion.release_guidance import ReleaseReconstructionGuidance
from mamihoi.diffusion.samplers import DEFAULT_STEPS, DiffusionSampler, SamplerOptions, guided_x0, sample
from mamihoi.diffusion.schedule import (
    NUM_TRAIN_TIMESTEPS,
    SAMPLERS,
    make_sampling_scheduler,
    make_train_scheduler,
)

__all__ = [
    "CONDITION_GROUPS",
    "CONDITION_KEYS",
    "DEFAULT_STEPS",
    "GUIDANCE_NAMES",
    "NUM_TRAIN_TIMESTEPS",
    "SAMPLERS",
    "DiffusionLoss",
    "DiffusionObjective",
    "DiffusionSampler",
    "LongSequence",
    "LongSequenceInputs",
    "FeetOnFloorGuidance",
    "GuidanceOptions",
    "HandObjectContactGuidance",
    "ObjectAboveFloorGuidance",
    "ObjectiveOptions",
    "ReconstructionGuidance",
    "ReleaseReconstructionGuidance",
    "SamplerOptions",
    "conditions_from_batch",
    "drop_conditions",
    "guided_x0",
    "make_sampling_scheduler",
    "make_train_scheduler",
    "module_window_sampler",
    "null_conditions",
    "sample",
    "sample_long_sequence",
]
