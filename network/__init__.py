"""The network room: wire format, key space, Zenoh sessions, link emulation and the relay."""
