"""What crosses the bus, and nothing else: envelope, typed bodies, msgpack codec, key expressions."""

PROTOCOL_VERSION = 1
