"""Messages published at every tick, serialized once and patched in place.

Converting a Python message to its C struct costs more than publishing it (an Odometry,
with its two 36-double covariances: about 18 us, against 1.5 us for its CDR bytes); the
lockstep loop publishes five to eight such messages per 15 ms tick. A
:class:`PatchedMessage` serializes a message once (``rclpy.serialization``) and finds,
by probing, the byte offset of each field that changes from tick to tick (stamps, poses,
twists, the state array); :meth:`PatchedMessage.cdr` then writes the new values into a
copy of those bytes with ``struct.pack_into``, and rclpy publishes them as they are
(``Publisher.publish(bytes)``). The offsets depend only on the strings in the message
(frame ids), which are fixed in the template; construction checks, with test values,
that the patched bytes deserialize to the patched message. (They are not compared byte for
byte: the serializer leaves CDR's alignment padding as it finds it in memory.)
"""

from __future__ import annotations

import struct
from copy import deepcopy

from rclpy.serialization import deserialize_message, serialize_message

_F64 = struct.Struct("<d")
_I32 = struct.Struct("<i")
_U32 = struct.Struct("<I")
_KINDS = {float: _F64, "int32": _I32, "uint32": _U32}


class TemplateError(RuntimeError):
    """A field could not be located in the template's bytes."""


def _resolve(msg, path: str):
    """``(owner, attribute or index)`` of a dotted path (``pose.pose.position.x``,
    ``data[3]``, ``poses[1].pose.position.x``)."""
    *parents, last = path.split(".")
    owner = msg
    for name in parents:
        if name.endswith("]"):
            name, _, index = name[:-1].partition("[")
            owner = getattr(owner, name)[int(index)]
        else:
            owner = getattr(owner, name)
    if last.endswith("]"):
        name, _, index = last[:-1].partition("[")
        return getattr(owner, name), int(index)
    return owner, last


def _get(owner, key):
    return owner[key] if isinstance(key, int) else getattr(owner, key)


def _set(owner, key, value) -> None:
    if isinstance(key, int):
        owner[key] = value
    else:
        setattr(owner, key, value)


class PatchedMessage:
    """``msg`` serialized once; ``fields`` (name -> (dotted path, kind)) patched per call.

    ``kind`` is ``float`` for a float64, ``"int32"`` / ``"uint32"`` for a stamp's
    ``sec`` / ``nanosec``. Fields not named keep the template's values.
    """

    def __init__(self, msg, fields: dict[str, tuple[str, object]]) -> None:
        self._msg = deepcopy(msg)
        self._names = tuple(fields)
        self._structs = tuple(_KINDS[kind] for _, kind in fields.values())
        self._offsets = tuple(self._locate(path, kind) for path, kind in fields.values())
        self._buf = bytearray(serialize_message(self._msg))
        self._type = type(self._msg)
        self._check(fields)

    def _locate(self, path: str, kind) -> int:
        owner, key = _resolve(self._msg, path)
        original = _get(owner, key)
        if isinstance(original, bool) or not isinstance(original, float if kind is float
                                                         else int):
            raise TemplateError(f"{path} holds {type(original).__name__}, not {kind}")
        offsets = None
        for probe in (_probe_value(kind, 1), _probe_value(kind, 2)):
            _set(owner, key, probe)
            data = serialize_message(self._msg)
            pattern = _KINDS[kind].pack(probe)
            found = {i for i in range(len(data)) if data.startswith(pattern, i)}
            offsets = found if offsets is None else offsets & found
        _set(owner, key, original)
        if len(offsets) != 1:
            raise TemplateError(f"cannot locate {path} in the serialized message")
        return offsets.pop()

    def _check(self, fields) -> None:
        values = {name: _probe_value(kind, 3 + i) for i, (name, (_, kind))
                  in enumerate(fields.items())}
        patched = self.cdr(**values)
        for name, (path, _) in fields.items():
            owner, key = _resolve(self._msg, path)
            _set(owner, key, values[name])
        if deserialize_message(patched, type(self._msg)) != self._msg:
            raise TemplateError("the patched bytes do not hold the patched message")

    @property
    def template(self) -> bytes:
        """The template's bytes (as :meth:`cdr` left them last)."""
        return bytes(self._buf)

    def offset(self, name: str) -> int:
        """Where field ``name`` lies in the bytes."""
        return self._offsets[self._names.index(name)]

    def cdr(self, **values) -> bytes:
        """The message's CDR bytes with ``values`` (by field name) written in."""
        buf = self._buf
        for name, packer, offset in zip(self._names, self._structs, self._offsets, strict=True):
            if name in values:
                packer.pack_into(buf, offset, values[name])
        return bytes(buf)


def _probe_value(kind, i: int):
    """A value whose bytes are unlikely anywhere else in a message (distinct per ``i``)."""
    if kind is float:
        return float.fromhex(f"0x1.{0x5a17c3e9d2b4f + i:013x}p-917")
    return 0x5A17C300 + i
