"""docs/protocol.md documents every message kind, error code and endpoint in the registry."""

from __future__ import annotations

import protocol  # noqa: F401 - registers every kind
from protocol import keys
from protocol.messages import ERROR_CODES, REGISTRY
from tests.helpers.paths import ROOT

DOC = (ROOT / "docs" / "protocol.md").read_text()


def test_every_kind_is_documented_with_its_fields():
    for kind, cls in REGISTRY.items():
        row = next((ln for ln in DOC.splitlines() if ln.startswith(f"| `{kind}` |")), None)
        assert row is not None, f"kind {kind} missing from docs/protocol.md"
        for field in cls.__struct_fields__:
            assert f"`{field}" in row, f"field {kind}.{field} missing from docs/protocol.md"


def test_every_error_code_and_endpoint_is_documented():
    for code in ERROR_CODES:
        assert f"| `{code}` |" in DOC
    for ep in keys.ENDPOINTS:
        assert f"/{ep}` |" in DOC
