"""Session log files checked with mcap's own reader (shared by the log tests)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jsonschema
from mcap.reader import make_reader

from hil.sessionlog import TOPICS, JsonDecoderFactory


def validate_all(path: Path) -> dict[str, int]:
    """Every message against its channel's schema, through mcap's seeking reader and a JSON
    decoder; returns the message count per topic."""
    counts: dict[str, int] = {}
    validators: dict[int, Any] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[JsonDecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        for schema, channel, _message, obj in reader.iter_decoded_messages():
            assert schema is not None and schema.encoding == "jsonschema"
            assert channel.message_encoding == "json"
            assert schema.name == TOPICS[channel.topic]
            if channel.id not in validators:
                spec = json.loads(schema.data)
                cls = jsonschema.validators.validator_for(spec)
                cls.check_schema(spec)
                validators[channel.id] = cls(spec)
            validators[channel.id].validate(obj)
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        assert sum(counts.values()) == summary.statistics.message_count
    return counts


def damaged(data: bytes, start: int, count: int = 60) -> bytes:
    """``data`` with ``count`` bytes from ``start`` XORed with 0x5A: the record holding them
    (a chunk, when ``start`` is inside one) no longer matches its CRC."""
    out = bytearray(data)
    for i in range(start, start + count):
        out[i] ^= 0x5A
    return bytes(out)
