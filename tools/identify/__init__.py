"""``haptics identify``: a device's dynamic parameters from a recorded bus log."""
