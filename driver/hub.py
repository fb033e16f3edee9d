"""Old import path of :mod:`driver.bus.hub` (moved there; kept so users' imports keep working)."""

import sys

import driver.bus.hub as _moved

sys.modules[__name__] = _moved
