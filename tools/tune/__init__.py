"""Tuning tools for the estimators (``python -m tools.tune.auto``)."""
