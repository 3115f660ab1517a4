"""Generate a user's interaction from a trained checkpoint: :class:`HOIPipeline` (``mamihoi generate``).

``HOIPipeline.from_checkpoint(path)(text, object=..., waypoints=...)`` returns a :class:`HOIResult`; inputs are
validated by :mod:`mamihoi.pipeline.inputs` (text, waypoints, poses) and :mod:`mamihoi.pipeline.objects` (meshes).
"""

from mamihoi.pipeline.inputs import Pose, check_text, check_waypoints, parse_pose, read_waypoints
from mamihoi.pipeline.objects import GenerationObject, load_object, object_assets
from mamihoi.pipeline.pipeline import HOIPipeline
from mamihoi.pipeline.result import HOIResult

__all__ = ["HOIPipeline", "HOIResult", "GenerationObject", "Pose", "load_object", "object_assets", "read_waypoints",
           "check_waypoints", "parse_pose", "check_text"]
