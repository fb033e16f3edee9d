"""Old import path of :mod:`firmware_sim.offline` (moved there; kept so users' imports keep working)."""

import sys

import firmware_sim.offline as _moved

sys.modules[__name__] = _moved
