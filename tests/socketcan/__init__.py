"""Tests that need a real SocketCAN channel (marker ``socketcan``); a package so that its conftest and
helpers do not shadow tests/conftest.py's module names."""
