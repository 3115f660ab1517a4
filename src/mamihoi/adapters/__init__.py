"""MaMi-HOI adapters for any motion DiT: GAPA (geometry) and KHA (waypoints), attachable without editing the model.

>>> from mamihoi.adapters import GAPA, KHA, Tokens, freeze_base, adapter_state_dict, debug_checks
"""

from mamihoi.adapters._hooks import AttachmentHandle, debug_checks
from mamihoi.adapters.freezing import freeze_base
from mamihoi.adapters.gapa import GAPA
from mamihoi.adapters.kha import KHA
from mamihoi.adapters.state import adapter_state_dict, load_adapter_state_dict
from mamihoi.adapters.tokens import Tokens

__all__ = ["GAPA", "KHA", "AttachmentHandle", "Tokens", "adapter_state_dict", "debug_checks", "freeze_base",
           "load_adapter_state_dict"]
