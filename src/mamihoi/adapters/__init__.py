"""MaMi-HOI adapters for any motion DiT: GAPA (geometry) and KHA (waypoints), attachable without editing the model.

>>> from mamihoi.adapters import GAPA, KHA, freeze_base
"""

from mamihoi.adapters._hooks import AttachmentHandle
from mamihoi.adapters.freezing import freeze_base
from mamihoi.adapters.gapa import GAPA
from mamihoi.adapters.kha import KHA

__all__ = ["GAPA", "KHA", "AttachmentHandle", "freeze_base"]
