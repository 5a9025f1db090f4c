"""LLRP 1.0.1 binary framing for the reader emulator, written from the standard (EPCglobal
LLRP 1.0.1, §4 and §16) and Impinj's Octane LLRP extensions, independently of sllurp (which
is the *client* under test, so the emulator must not borrow its codec).

Framing (big-endian):

- message: ``u16 (rsvd:3 | ver:3 | type:10)``, ``u32 length`` (header included),
  ``u32 message id``; a custom message (type 1023) adds ``u32 vendor, u8 subtype``;
- TLV parameter: ``u16 (rsvd:6 | type:10)``, ``u16 length`` (header included); a custom
  parameter (type 1023) adds ``u32 vendor, u32 subtype``;
- TV parameter: ``u8 (1 | type:7)`` then a value of a fixed size per type.

:func:`parse_params` turns a parameter block into a list of :class:`Param` (children
decoded lazily by :meth:`Param.children`), which is all the emulator needs to read the
client's ADD_ROSPEC and SET_READER_CONFIG.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

VERSION = 1
TYPE_CUSTOM = 1023
VENDOR_IMPINJ = 25882

# message types (LLRP §16.1)
GET_READER_CAPABILITIES = 1
GET_READER_CONFIG = 2
SET_READER_CONFIG = 3
CLOSE_CONNECTION_RESPONSE = 4
GET_READER_CAPABILITIES_RESPONSE = 11
GET_READER_CONFIG_RESPONSE = 12
SET_READER_CONFIG_RESPONSE = 13
CLOSE_CONNECTION = 14
ADD_ROSPEC = 20
DELETE_ROSPEC = 21
START_ROSPEC = 22
STOP_ROSPEC = 23
ENABLE_ROSPEC = 24
DISABLE_ROSPEC = 25
ADD_ROSPEC_RESPONSE = 30
DELETE_ROSPEC_RESPONSE = 31
START_ROSPEC_RESPONSE = 32
STOP_ROSPEC_RESPONSE = 33
ENABLE_ROSPEC_RESPONSE = 34
DISABLE_ROSPEC_RESPONSE = 35
ADD_ACCESSSPEC = 40
DELETE_ACCESSSPEC = 41
DELETE_ACCESSSPEC_RESPONSE = 51
RO_ACCESS_REPORT = 61
KEEPALIVE = 62
READER_EVENT_NOTIFICATION = 63
ENABLE_EVENTS_AND_REPORTS = 64
KEEPALIVE_ACK = 72
ERROR_MESSAGE = 100
# Impinj custom messages (subtypes)
IMPINJ_ENABLE_EXTENSIONS = 21
IMPINJ_ENABLE_EXTENSIONS_RESPONSE = 22

RESPONSE_OF = {
    GET_READER_CONFIG: GET_READER_CONFIG_RESPONSE,
    SET_READER_CONFIG: SET_READER_CONFIG_RESPONSE,
    CLOSE_CONNECTION: CLOSE_CONNECTION_RESPONSE,
    ADD_ROSPEC: ADD_ROSPEC_RESPONSE,
    DELETE_ROSPEC: DELETE_ROSPEC_RESPONSE,
    START_ROSPEC: START_ROSPEC_RESPONSE,
    STOP_ROSPEC: STOP_ROSPEC_RESPONSE,
    ENABLE_ROSPEC: ENABLE_ROSPEC_RESPONSE,
    DISABLE_ROSPEC: DISABLE_ROSPEC_RESPONSE,
    DELETE_ACCESSSPEC: DELETE_ACCESSSPEC_RESPONSE,
}

# parameter types (LLRP §16.2)
P_UTC_TIMESTAMP = 128
P_GENERAL_DEVICE_CAPABILITIES = 137
P_RECEIVE_SENSITIVITY_ENTRY = 139
P_PER_ANTENNA_AIR_PROTOCOL = 140
P_GPIO_CAPABILITIES = 141
P_LLRP_CAPABILITIES = 142
P_REGULATORY_CAPABILITIES = 143
P_UHF_BAND_CAPABILITIES = 144
P_TX_POWER_ENTRY = 145
P_FREQUENCY_INFORMATION = 146
P_FREQUENCY_HOP_TABLE = 147
P_FIXED_FREQUENCY_TABLE = 148
P_ROSPEC = 177
P_AISPEC = 183
P_INVENTORY_PARAMETER_SPEC = 186
P_ANTENNA_CONFIGURATION = 222
P_RF_TRANSMITTER = 224
P_RO_REPORT_SPEC = 237
P_TAG_REPORT_CONTENT_SELECTOR = 238
P_TAG_REPORT_DATA = 240
P_EPC_DATA = 241
P_READER_EVENT_NOTIFICATION_DATA = 246
P_CONNECTION_ATTEMPT_EVENT = 256
P_CONNECTION_CLOSE_EVENT = 257
P_LLRP_STATUS = 287
P_C1G2_LLRP_CAPABILITIES = 327
P_UHF_C1G2_RF_MODE_TABLE = 328
P_UHF_C1G2_RF_MODE_ENTRY = 329
P_C1G2_INVENTORY_COMMAND = 330
P_KEEPALIVE_SPEC = 220
# TV parameter types
TV_ANTENNA_ID = 1
TV_FIRST_SEEN_UTC = 2
TV_LAST_SEEN_UTC = 4
TV_PEAK_RSSI = 6
TV_CHANNEL_INDEX = 7
TV_TAG_SEEN_COUNT = 8
TV_ROSPEC_ID = 9
TV_EPC96 = 13
TV_SIZES = {1: 2, 2: 8, 3: 8, 4: 8, 5: 8, 6: 1, 7: 2, 8: 2, 9: 4, 10: 2, 11: 2, 12: 2,
            13: 12, 14: 2, 15: 2, 16: 4, 17: 2, 18: 4, 19: 2, 20: 2}
# Impinj custom parameter subtypes
IMPINJ_SEARCH_MODE = 23
IMPINJ_FIXED_FREQUENCY_LIST = 26
IMPINJ_TAG_REPORT_CONTENT_SELECTOR = 50
IMPINJ_ENABLE_RF_PHASE_ANGLE = 52
IMPINJ_ENABLE_PEAK_RSSI = 53
IMPINJ_RF_PHASE_ANGLE = 56
IMPINJ_PEAK_RSSI = 57
IMPINJ_ENABLE_RF_DOPPLER = 67
IMPINJ_RF_DOPPLER = 68

# LLRPStatus codes (§16.2.8.1)
STATUS_SUCCESS = 0
STATUS_PARAMETER_ERROR = 100
STATUS_FIELD_ERROR = 101
STATUS_UNSUPPORTED_MESSAGE = 109
STATUS_A_OUT_OF_RANGE = 301
STATUS_DEVICE_ERROR = 401
# ConnectionAttemptEvent status (§16.2.7.6.10)
CONN_SUCCESS = 0
CONN_CLIENT_EXISTS = 2
CONN_ANOTHER_ATTEMPTED = 4

HEADER = struct.Struct(">HII")
CUSTOM_HEADER = struct.Struct(">IB")


class LLRPFramingError(ValueError):
    """A byte stream that is not LLRP."""


# ------------------------------------------------------------------------------ encode
def message(msg_type: int, msg_id: int, body: bytes = b"", *, vendor: int | None = None,
            subtype: int | None = None) -> bytes:
    """One LLRP message: header + ``body``; ``vendor``/``subtype`` for a custom one."""
    extra = b""
    if msg_type == TYPE_CUSTOM:
        extra = CUSTOM_HEADER.pack(vendor or 0, subtype or 0)
    length = HEADER.size + len(extra) + len(body)
    return HEADER.pack((VERSION << 10) | msg_type, length, msg_id & 0xFFFFFFFF) + extra + body


def tlv(param_type: int, body: bytes = b"", *children: bytes) -> bytes:
    """A TLV parameter of ``param_type`` holding ``body`` then ``children``."""
    data = body + b"".join(children)
    return struct.pack(">HH", param_type & 0x3FF, 4 + len(data)) + data


def custom(subtype: int, body: bytes = b"", *children: bytes,
           vendor: int = VENDOR_IMPINJ) -> bytes:
    """A custom (vendor) TLV parameter."""
    data = body + b"".join(children)
    return struct.pack(">HHII", TYPE_CUSTOM, 12 + len(data), vendor, subtype) + data


def tv(param_type: int, fmt: str, value: int | bytes) -> bytes:
    """A TV parameter: type byte with the high bit set, then ``struct.pack(fmt, value)``."""
    return bytes([0x80 | param_type]) + struct.pack(">" + fmt, value)


def status(code: int = STATUS_SUCCESS, text: str = "") -> bytes:
    """An LLRPStatus parameter."""
    raw = text.encode()
    return tlv(P_LLRP_STATUS, struct.pack(">HH", code, len(raw)) + raw)


# ------------------------------------------------------------------------------ decode
@dataclass(frozen=True)
class Message:
    """A decoded message header and its raw body."""

    type: int
    id: int
    body: bytes
    vendor: int = 0
    subtype: int = 0

    @property
    def key(self) -> tuple[int, int]:
        """``(type, subtype)``: custom messages are told apart by subtype."""
        return (self.type, self.subtype if self.type == TYPE_CUSTOM else 0)


def split_messages(buf: bytearray) -> list[Message]:
    """Take every complete message off the front of ``buf`` (modified in place)."""
    out: list[Message] = []
    while len(buf) >= HEADER.size:
        word, length, msg_id = HEADER.unpack_from(buf)
        if length < HEADER.size or length > 1 << 24:
            raise LLRPFramingError(f"bad LLRP message length {length}")
        if len(buf) < length:
            break
        msg_type = word & 0x3FF
        start, vendor, subtype = HEADER.size, 0, 0
        if msg_type == TYPE_CUSTOM:
            vendor, subtype = CUSTOM_HEADER.unpack_from(buf, start)
            start += CUSTOM_HEADER.size
        out.append(Message(msg_type, msg_id, bytes(buf[start:length]), vendor, subtype))
        del buf[:length]
    return out


@dataclass(frozen=True)
class Param:
    """One decoded parameter: ``type`` (TV types < 128 as themselves), custom ``vendor``/
    ``subtype`` and the ``body`` after its header."""

    type: int
    body: bytes
    vendor: int = 0
    subtype: int = 0

    def children(self, skip: int) -> list[Param]:
        """The sub-parameters after ``skip`` bytes of fixed fields."""
        return parse_params(self.body[skip:])

    def find(self, skip: int, param_type: int, subtype: int = 0) -> Param | None:
        """The first child of ``param_type`` (and custom ``subtype``), or None."""
        for p in self.children(skip):
            if p.type == param_type and (param_type != TYPE_CUSTOM or p.subtype == subtype):
                return p
        return None


def parse_params(data: bytes) -> list[Param]:
    """Decode a block of consecutive TV and TLV parameters."""
    out: list[Param] = []
    i = 0
    while i < len(data):
        first = data[i]
        if first & 0x80:
            t = first & 0x7F
            if t not in TV_SIZES:
                raise LLRPFramingError(f"unknown TV parameter type {t}")
            n = TV_SIZES[t]
            out.append(Param(t, data[i + 1:i + 1 + n]))
            i += 1 + n
            continue
        if len(data) - i < 4:
            raise LLRPFramingError("truncated parameter header")
        word, length = struct.unpack_from(">HH", data, i)
        if length < 4 or i + length > len(data):
            raise LLRPFramingError(f"bad parameter length {length}")
        t = word & 0x3FF
        if t == TYPE_CUSTOM:
            vendor, subtype = struct.unpack_from(">II", data, i + 4)
            out.append(Param(t, data[i + 12:i + length], vendor, subtype))
        else:
            out.append(Param(t, data[i + 4:i + length]))
        i += length
    return out
