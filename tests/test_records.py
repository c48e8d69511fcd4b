"""The typed log topics: their field names are the log format, and the writer registers their real schemas."""

from __future__ import annotations

import json

import pytest

from armor_mav.daemon import records as r
from armor_mav.flightlog import FlightLog, iter_records, read_flight

# The payload keys as logs have always carried them: a change here breaks replay of old logs.
LEGACY_FIELDS = {
    "/armor/tick": ["tick", "t_boot", "wp", "goal", "pos", "obs", "reset", "action", "setpoint", "sent", "ok",
                    "reason", "compute_us", "latency_us", "alerts_active"],
    "/armor/state": ["phase", "reason", "mode", "armed", "waypoint"],
    "/armor/safety": ["reason", "hold", "holds"],
    "/armor/alert": ["t", "t_boot", "kind", "event", "p", "sigma_ratio", "text"],
    "/armor/timesync": ["rtt_ms", "offset_ms"],
    "/sim/ground_truth": ["source", "pos", "vel", "euler", "lat", "lon", "alt"],
}

EXAMPLES = [
    r.TickRecord(3, 12.5, 0, [10.0, 0.0, -5.0], [1.0, 0.0, -5.0], [-9.0] + [0.0] * 11, False, [1.0, 0.0, 0.0],
                 [4.0, 0.0, -5.0], [4.0, 0.0, -5.0], True, "", 410.0, 930.0, ["gps"],
                 {"mu": [0.1, 0.2], "attack_probs": [0.1, 0.9, 0, 0, 0, 0]}),
    r.StateRecord("active", "OFFBOARD confirmed by heartbeat", "OFFBOARD", True, 0),
    r.SafetyRecord("setpoint jump 7.0 m", hold=[1.0, 2.0, -5.0]),
    r.SafetyRecord("controller late (hold guard)", holds=4),
    r.AlertRecord(5.5, 17.5, "gps", "suspected", 0.93, 3.0, "ARMOR: GPS spoofing suspected (p=0.93)"),
    r.TimesyncRecord(0.4, -12.25),
    r.GroundTruthRecord("HIL_STATE_QUATERNION", [1.0, 2.0, -3.0], [0.1, 0.0, 0.0], [0.0, 0.0, 1.5], 47.4, 8.5, 491.0),
]

_JSON_TYPES = {"number": (int, float), "integer": int, "string": str, "boolean": bool, "array": list,
               "object": dict, "null": type(None)}


def _conforms(value, schema) -> bool:
    """A small JSON-schema check: ``type`` (bool is not a number) and array ``items``."""
    types = schema.get("type")
    if types is None:
        return True
    types = [types] if isinstance(types, str) else types
    ok = any(isinstance(value, _JSON_TYPES[t]) and not (t in ("number", "integer") and isinstance(value, bool))
             for t in types)
    if ok and isinstance(value, list) and "items" in schema:
        ok = all(_conforms(v, schema["items"]) for v in value)
    return ok


def test_every_topic_keeps_its_field_names():
    assert set(r.BY_TOPIC) == set(LEGACY_FIELDS)
    for topic, fields in LEGACY_FIELDS.items():
        names = [n for n in r.BY_TOPIC[topic].names() if n != "info"]
        assert names == fields, topic


@pytest.mark.parametrize("rec", EXAMPLES, ids=lambda x: type(x).__name__)
def test_payload_round_trip_and_schema(rec):
    payload = rec.payload()
    assert type(rec).from_payload(json.loads(json.dumps(payload))) == rec
    schema = type(rec).schema()
    assert schema["type"] == "object" and schema["title"] == type(rec).schema_name()
    for key in schema["required"]:
        assert key in payload, key
    for key, value in payload.items():
        prop = schema["properties"].get(key)
        assert prop is not None or schema.get("additionalProperties"), key
        assert prop is None or (prop["description"] and _conforms(value, prop)), (key, value, prop)


def test_safety_payload_carries_only_the_fields_of_its_kind():
    assert r.SafetyRecord("x", hold=[1.0, 2.0, 3.0]).payload() == {"reason": "x", "hold": [1.0, 2.0, 3.0]}
    assert r.SafetyRecord("y", holds=2).payload() == {"reason": "y", "holds": 2}


def test_tick_info_is_written_as_top_level_keys():
    p = EXAMPLES[0].payload()
    assert p["mu"] == [0.1, 0.2] and "info" not in p
    assert r.TickRecord.from_payload(p).info == {"mu": [0.1, 0.2], "attack_probs": [0.1, 0.9, 0, 0, 0, 0]}


def test_partial_payloads_of_older_logs_read_as_none():
    a = r.AlertRecord.from_payload({"t_boot": 3.0, "kind": "gps", "event": "suspected", "text": "x"})
    assert a.t is None and a.sigma_ratio is None and a.kind == "gps"


def test_writer_registers_the_real_schemas(tmp_path):
    p = tmp_path / "f.mcap"
    log = FlightLog(p)
    for rec in EXAMPLES:
        log.record(rec)
    log.write("/armor/tick", {"tick": 99})  # the plain write path gets the same schema
    log.close()
    from mcap.records import Channel, Schema

    schemas = {s.id: s for s in iter_records(p) if isinstance(s, Schema)}
    channels = {c.topic: schemas[c.schema_id] for c in iter_records(p) if isinstance(c, Channel)}
    for topic, cls in r.BY_TOPIC.items():
        s = channels[topic]
        assert s.name == cls.schema_name() and s.encoding == "jsonschema"
        assert json.loads(s.data) == cls.schema() and json.loads(s.data)["properties"], topic
    fd = read_flight(p)
    assert [m.data for m in fd.on("/armor/safety")] == [EXAMPLES[2].payload(), EXAMPLES[3].payload()]
    assert fd.on("/armor/tick")[0].data == EXAMPLES[0].payload()
