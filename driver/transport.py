"""Old import path of :mod:`driver.bus.transport` (moved there; kept so users' imports keep working)."""

import sys

import driver.bus.transport as _moved

sys.modules[__name__] = _moved
