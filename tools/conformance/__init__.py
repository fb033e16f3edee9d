"""The conformance kit: a host-side tester of a device on a bus against docs/protocol.md."""
