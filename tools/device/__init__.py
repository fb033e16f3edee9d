"""``haptics device``: device files (estimator/device_file.py) from the command line."""
