"""Old import path of :mod:`driver.bus.rt` (moved there; kept so users' imports keep working)."""

import sys

import driver.bus.rt as _moved

sys.modules[__name__] = _moved
