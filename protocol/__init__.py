"""What crosses the bus, and nothing else: envelope, typed bodies, msgpack codec, keys."""

PROTOCOL_VERSION = 1

# Register every message kind whenever the protocol is imported.
from protocol import ccl as _ccl  # noqa: E402,F401
from protocol import dsi as _dsi  # noqa: E402,F401
from protocol import live as _live  # noqa: E402,F401
from protocol import status as _status  # noqa: E402,F401
