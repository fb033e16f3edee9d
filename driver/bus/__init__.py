"""The bus plumbing both ends share: transports and their command-line options
(:mod:`driver.bus.transport`), the loopback socketcand-protocol hub (:mod:`driver.bus.hub`) and the
real-time helpers (:mod:`driver.bus.rt`).

Imports only :mod:`driver.protocol` of the project, so the device side (``firmware_sim``) may use it
without knowing the host's client or daemon (``tests/test_layout.py`` enforces it).
"""
