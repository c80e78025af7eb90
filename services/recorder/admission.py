"""Which payloads the recorder stores: those the key's message type decodes.

A hostile or broken publisher on an allowed key could otherwise fill the recording
with garbage, which every reader of the file then has to skip. The recorder stores a
payload only if it decodes as the key's message type (``common/keys.py``'s table);
everything else is counted per key and reason, and the counts, not the payloads, go
into the file (the ``mimics.rejected`` metadata record). Decoding costs about 2 µs a
payload: the recorder's whole budget at the station's few hundred messages a second.
"""

from __future__ import annotations

from collections import Counter
from typing import Any

from common import messages as m
from common.keys import message_type_for

__all__ = ["Admission"]


class Admission:
    """``reason(key, payload)``: "" to store it, else why not (and it is counted)."""

    def __init__(self) -> None:
        self._types: dict[str, Any] = {}
        self.rejected: Counter[tuple[str, str]] = Counter()

    def reason(self, key: str, payload: bytes) -> str:
        expected = self._types.get(key)
        if expected is None:
            expected = self._types[key] = message_type_for(key) or False
        if expected is False:
            why = "not a key of the key table"
        else:
            try:
                m.decode(payload, expected)
                return ""
            except m.MessageRejected as exc:
                why = str(exc).split(":")[0]  # the kind, not the payload's details
        self.rejected[(key, why)] += 1
        return why

    def counts(self) -> dict[str, str]:
        """``{"<key> (<reason>)": "<count>"}`` for the metadata record."""
        return {f"{k} ({why})": str(n) for (k, why), n in sorted(self.rejected.items())}
