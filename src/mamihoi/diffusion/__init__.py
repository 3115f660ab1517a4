"""Diffusion: cosine schedule (x0 prediction) on diffusers schedulers, the training objective with its
auxiliary losses and condition dropout, samplers (DDPM / DDIM / DPM-Solver++) with classifier-free guidance
and inpainting, and reconstruction guidance (ours, and the release's).
"""

from mamihoi.diffusion.conditions import (
    CONDITION_GROUPS,
    CONDITION_KEYS,
    conditions_from_batch,
    drop_conditions,
    null_conditions,
)
from mamihoi.diffusion.guidance import (
    FeetOnFloorGuidance,
    HandObjectContactGuidance,
    ObjectAboveFloorGuidance,
    ReconstructionGuidance,
)
from mamihoi.diffusion.objective import DiffusionLoss, DiffusionObjective
from mamihoi.diffusion.release_guidance import ReleaseReconstructionGuidance
from mamihoi.diffusion.samplers import DEFAULT_STEPS, DiffusionSampler, guided_x0, sample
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
    "NUM_TRAIN_TIMESTEPS",
    "SAMPLERS",
    "DiffusionLoss",
    "DiffusionObjective",
    "DiffusionSampler",
    "FeetOnFloorGuidance",
    "HandObjectContactGuidance",
    "ObjectAboveFloorGuidance",
    "ReconstructionGuidance",
    "ReleaseReconstructionGuidance",
    "conditions_from_batch",
    "drop_conditions",
    "guided_x0",
    "make_sampling_scheduler",
    "make_train_scheduler",
    "null_conditions",
    "sample",
]
