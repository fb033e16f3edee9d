"""Bus traffic tools: ``haptics log`` (record), ``haptics decode`` (DBC decode) and bus-load
arithmetic (``python -m tools.buslog.busload``)."""
