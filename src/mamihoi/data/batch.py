"""Moved to :mod:`mamihoi.format.batch` (the shared vocabulary); this name stays an alias of that module."""

import sys

from mamihoi.format import batch as _moved

sys.modules[__name__] = _moved
