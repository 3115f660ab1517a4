"""The paper's evaluation metrics as torchmetrics classes, with their pure tensor functions in ``functional``.

``HOIMetrics`` computes every table column from decoded ``HOIMotion`` batches; the member classes can be used
alone. All values are per-sequence means averaged over sequences, in the paper's units (cm).
"""

from mamihoi.metrics import functional
from mamihoi.metrics._inputs import ObjectGeometry
from mamihoi.metrics.collection import COLUMNS, HOIMetrics
from mamihoi.metrics.condition import ConditionMatching
from mamihoi.metrics.contact import HandObjectInteraction
from mamihoi.metrics.feet import FootQuality
from mamihoi.metrics.penetration import HandPenetration, hand_signed_distance
from mamihoi.metrics.perceptual import (
    Diversity, FrechetDistance, MatchingDistance, MultiModality, RPrecision, TextMotionMetrics,
)
from mamihoi.metrics.reconstruction import GroundTruthDifference

__all__ = [
    "functional",
    "COLUMNS",
    "HOIMetrics",
    "ObjectGeometry",
    "ConditionMatching",
    "FootQuality",
    "HandObjectInteraction",
    "HandPenetration",
    "GroundTruthDifference",
    "hand_signed_distance",
    "FrechetDistance",
    "RPrecision",
    "MatchingDistance",
    "Diversity",
    "MultiModality",
    "TextMotionMetrics",
]
