"""The e-stop body's optional request_id and tapped_at: taken when usable, else ignored, never refused."""

from __future__ import annotations

from datetime import UTC, datetime

from server.schemas import estop_body


def test_request_id_and_tap_time_are_read_from_json_and_forms() -> None:
    body = estop_body(
        b'{"reason": "fell", "request_id": "t-1", "tapped_at": "2026-12-23T15:00:01.250Z"}', "application/json"
    )
    assert (body.reason, body.request_id) == ("fell", "t-1")
    assert body.tapped_at == datetime(2026, 12, 23, 15, 0, 1, 250000, tzinfo=UTC)
    form = estop_body(
        b"reason=fell&request_id=t-2&tapped_at=2026-12-23T16:00:00%2B01:00", "application/x-www-form-urlencoded"
    )
    assert (form.request_id, form.tapped_at) == ("t-2", datetime(2026, 12, 23, 15, 0, tzinfo=UTC))
    naive = estop_body(b'{"request_id": "t-3", "tapped_at": "2026-12-23T15:00:00"}', "application/json")
    assert naive.tapped_at == datetime(2026, 12, 23, 15, 0, tzinfo=UTC)  # no zone: UTC


def test_unusable_fields_are_ignored_and_the_reason_still_recorded() -> None:
    for raw in (
        b'{"reason": "r", "request_id": "' + b"x" * 65 + b'", "tapped_at": "yesterday"}',
        b'{"reason": "r", "request_id": 7, "tapped_at": 1766502000}',
        b'{"reason": "r", "request_id": "", "tapped_at": null}',
        b'{"reason": "r", "request_id": "a\\u0000b", "tapped_at": "2026-13-45T99:00:00"}',
    ):
        body = estop_body(raw, "application/json")
        assert (body.reason, body.request_id, body.tapped_at) == ("r", None, None), raw
    for raw, media in ((b"[1, 2]", "application/json"), (b"strap", "text/plain"), (b"", ""), (b"\xff{", "")):
        body = estop_body(raw, media)
        assert body.request_id is None and body.tapped_at is None and body.reason.startswith(("operator", "strap"))
