"""MAVLink 2 signing for the SITL: pymavlink's signing state on each link, and refusals.

The SITL gets the 32-byte key itself (``SitlConfig.signing_key``); the key file is the CLI's business
(``armor-mav sitl --signing-key FILE`` reads it with ``armor_mav.signing_key``, the same reader the
daemon uses).

Signing itself is pymavlink's: each link's parser is a :class:`SigningParser` whose ``signing``
(``MAVLinkSigning``) holds the key, the link id and timestamp of what this link sends, and the last
timestamp accepted per (link id, system, component) stream. pymavlink's decoder checks every signed
frame and refuses an unsigned one unless :func:`allow_unsigned` lets it pass (HEARTBEAT and
RADIO_STATUS, as the issue asks; PX4 lets RADIO_STATUS, ADSB_VEHICLE and COLLISION pass). A refused
frame reaches the handlers as a :class:`SigningRefusal`, never as its message.
"""

from __future__ import annotations

import time

from pymavlink.dialects.v20 import common as mavlink

KEY_BYTES = 32
UNSIGNED_OK = frozenset({mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_RADIO_STATUS})
SIGNING_EPOCH = 1420070400  # 2015-01-01 00:00 UTC in Unix seconds: MAVLink signing's epoch
TICKS_PER_S = 100_000  # signing timestamps count 10 microsecond ticks
REFUSED = "SIGNING_REFUSED"  # get_type() of a SigningRefusal
_SIGNATURE_ERROR = "Invalid signature"  # pymavlink's reason on the BAD_DATA of a refused frame


def wall_timestamp(now: float | None = None) -> int:
    """The wall clock as a signing timestamp (10 us ticks since 2015), as pymavlink and MAVProxy compute it."""
    now = time.time() if now is None else now
    return int((max(now, SIGNING_EPOCH) - SIGNING_EPOCH) * TICKS_PER_S)


def allow_unsigned(mav: mavlink.MAVLink, msg_id: int) -> bool:
    """pymavlink's ``allow_unsigned_callback``: the messages that may arrive unsigned while signing is on."""
    return msg_id in UNSIGNED_OK


class SigningParser(mavlink.MAVLink):
    """pymavlink's parser, except that a frame whose signature fails does not move its stream's timestamp.

    (pymavlink records the timestamp before it checks the signature, so one forged frame with a
    far-future timestamp would make every later genuine frame of that stream look like a replay.)
    """

    # The same fix stands in armor_mav/daemon/connection.py:
    # the import rule keeps the SITL and the daemon apart, and both need this pymavlink repair.
    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:  # noqa: N803
        stream = (msgbuf[-13], srcSystem, srcComponent)
        before = self.signing.stream_timestamps.get(stream)
        ok = super().check_signature(msgbuf, srcSystem, srcComponent)
        if not ok:
            if before is None:
                self.signing.stream_timestamps.pop(stream, None)
            else:
                self.signing.stream_timestamps[stream] = before
        return ok


def set_key(signing: mavlink.MAVLinkSigning, key: bytes | None, link_id: int, initial_timestamp: int = 0) -> None:
    """Sign with ``key`` (None: signing off, accept everything) as link ``link_id``; timestamps never go back."""
    signing.secret_key = key
    signing.sign_outgoing = key is not None
    signing.allow_unsigned_callback = allow_unsigned if key is not None else None
    signing.link_id = link_id
    signing.timestamp = max(signing.timestamp, initial_timestamp, wall_timestamp())


_CARRIER = mavlink.MAVLink_message(0, "SIGNED_FRAME")  # pymavlink signs a message's _msgbuf in place


def sign_frame(frame: bytearray, mav: mavlink.MAVLink) -> None:
    """Append pymavlink's signature (link id, timestamp, 6-byte SHA-256 digest) to a whole MAVLink 2 frame.

    The frame must already carry ``MAVLINK_IFLAG_SIGNED`` in its header and its CRC. The timestamp is
    kept at least the wall clock, so a long-running link is never taken for a replay by a new peer.
    """
    signing = mav.signing
    signing.timestamp = max(signing.timestamp, wall_timestamp())
    _CARRIER._msgbuf = frame
    _CARRIER.sign_packet(mav)
    _CARRIER._msgbuf = bytearray()


class SigningRefusal:
    """A frame pymavlink refused for its signature, in place of the message: who sent what, and why."""

    def __init__(self, frame: bytes | bytearray) -> None:
        if len(frame) >= mavlink.HEADER_LEN_V2 and frame[0] == mavlink.PROTOCOL_MARKER_V2:
            signed = frame[2] & mavlink.MAVLINK_IFLAG_SIGNED
            self.src, msg_id = (frame[5], frame[6]), frame[7] | frame[8] << 8 | frame[9] << 16
        elif len(frame) >= mavlink.HEADER_LEN_V1:  # MAVLink 1 has no signature
            signed, self.src, msg_id = 0, (frame[3], frame[4]), frame[5]
        else:
            signed, self.src, msg_id = 0, (0, 0), -1
        self.kind = "bad_signature" if signed else "unsigned"
        cls = mavlink.mavlink_map.get(msg_id)
        self.msg_name = cls.msgname if cls is not None else f"message {msg_id}"

    def get_type(self) -> str:
        return REFUSED

    def get_srcSystem(self) -> int:  # noqa: N802 - pymavlink's spelling
        return self.src[0]

    def get_srcComponent(self) -> int:  # noqa: N802
        return self.src[1]


def refusal_of(bad: mavlink.MAVLink_message) -> SigningRefusal | None:
    """The :class:`SigningRefusal` a BAD_DATA stands for, or None when it is bad for another reason."""
    if getattr(bad, "reason", None) != _SIGNATURE_ERROR:
        return None
    return SigningRefusal(bad.data)
