"""Moved to :mod:`mamihoi.format.representation` (the shared vocabulary); this name stays an alias of that module."""

import sys

from mamihoi.format import representation as _moved

sys.modules[__name__] = _moved
