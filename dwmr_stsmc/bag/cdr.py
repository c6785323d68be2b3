"""The one reader of ROS 2's wire format in this package: the same fields of many records at once.

A *record* is a serialized message, or one element of a sequence inside a message (a
``nav_msgs/Path``'s poses). :class:`CdrRecords` is a cursor over records that share one
type: each call (:meth:`~CdrRecords.take`, :meth:`~CdrRecords.skip`,
:meth:`~CdrRecords.skip_string`, :meth:`~CdrRecords.stamp`) reads or steps over the next
field of every record and returns a numpy column, one row per record. Only little-endian
CDR is read (XCDR1, encapsulation ``00 01``, what ROS 2 publishes); alignment counts from
the end of the 4-byte encapsulation header. Bytes that do not fit raise :class:`CdrError`,
and the callers then take a deserializer instead (rosbags', rclpy's).

The records lie in memory in one of two ways, behind one interface:

- **at one stride** -- every record has the same layout, so a field is at the same offset
  in each and is cut from all of them by slicing, without index arrays: the elements of a
  sequence at a fixed stride inside one message (:meth:`~CdrRecords.repeat`; a string
  whose length differs between them is refused), or messages that all have one length
  (:meth:`~CdrRecords.of_messages`: for the types read here -- fixed-size fields before
  and after their strings -- equal lengths mean equal offsets of those fields; the
  strings' lengths are read from the first message);
- **per record** -- messages of different lengths: each keeps its own position, and every
  field is gathered with index arrays.

Which one is used follows from the data; the values read are the same
(``test/test_bag_decode.py``, ``test/test_faults_fuzz.py``).
"""

from __future__ import annotations

import numpy as np

from dwmr_stsmc.bag.errors import CdrError

LITTLE_ENDIAN = b"\x00\x01"   # encapsulation of plain CDR, little endian
HEADER_SIZE = 4
MAX_ALIGN = 8


def _aligned(offset, n: int):
    return (offset + n - 1) // n * n


class CdrRecords:
    """A cursor over the same fields of ``count`` CDR records (see the module docstring).

    Build one with :meth:`of_messages`, :meth:`of_message` or :meth:`repeat`.
    """

    def __init__(self, *, count: int, buf=None, first: int = 0, stride: int = 0,
                 base: int = 0, off: int = 0, messages: list | None = None, pos=None,
                 ends=None, bases=None) -> None:
        self.count = count
        # At one stride: record k is buf[first + k * stride : first + (k + 1) * stride]
        # (or messages[k]); the cursor is one offset from each record's start, and ``base``
        # is where CDR alignment counts from, relative to the start of record 0.
        self._buf = buf
        self._first = first
        self._stride = stride
        self._messages = messages
        self._base = base
        self._off = off
        # Per record: absolute positions, ends and alignment bases in ``buf``.
        self._pos = pos
        self._ends = ends
        self._bases = bases

    # --- construction ------------------------------------------------------------------
    @classmethod
    def of_messages(cls, data: list) -> "CdrRecords":
        """One record per serialized message of ``data`` (a non-empty list of bytes)."""
        if not data:
            raise CdrError("no messages")
        lengths = np.fromiter(map(len, data), dtype=np.int64, count=len(data))
        if np.any(lengths < HEADER_SIZE):
            raise CdrError("message shorter than its CDR header")
        n = int(lengths[0])
        if np.all(lengths == n) and all(d[:2] == LITTLE_ENDIAN for d in data):
            return cls(count=len(data), messages=data, stride=n, base=HEADER_SIZE,
                       off=HEADER_SIZE)
        ends = np.cumsum(lengths)
        starts = ends - lengths
        buf = np.frombuffer(b"".join(data), dtype=np.uint8)
        # Encapsulation: 0x00 0x01 is CDR little endian (0x00 0x00 would be big endian).
        if np.any(buf[starts] != 0) or np.any(buf[starts + 1] != 1):
            raise CdrError("not little-endian CDR")
        bases = starts + HEADER_SIZE
        return cls(count=len(data), buf=buf, pos=bases.copy(), ends=ends, bases=bases)

    @classmethod
    def of_message(cls, data) -> "CdrRecords":
        """One serialized message (bytes or a buffer) as a single record."""
        buf = np.frombuffer(data, dtype=np.uint8)
        if buf.size < HEADER_SIZE or bytes(buf[:2]) != LITTLE_ENDIAN:
            raise CdrError("not little-endian CDR")
        return cls(count=1, buf=buf, stride=buf.size, base=HEADER_SIZE, off=HEADER_SIZE)

    def repeat(self, start: int, count: int, stride: int) -> "CdrRecords":
        """The ``count`` records of ``stride`` bytes each that follow offset ``start`` of
        this single record: the elements of a sequence of one fixed-size layout.

        ``stride`` must keep the alignment (a multiple of 8), and the records must lie
        inside this one."""
        if self.count != 1 or self._buf is None or self._pos is not None:
            raise CdrError("a sequence is read from a single record")
        if stride <= 0 or stride % MAX_ALIGN or start < 0 or start + count * stride > self._stride:
            raise CdrError("sequence elements not at one stride inside the message")
        return CdrRecords(count=count, buf=self._buf, first=self._first + start, stride=stride,
                          base=self._base - start)

    # --- where the cursor is -----------------------------------------------------------
    @property
    def offset(self) -> int:
        """The cursor's offset from the start of each record (records at one stride)."""
        if self._pos is not None:
            raise CdrError("records of different layouts have no common offset")
        return self._off

    @property
    def size(self) -> int:
        """The length of each record (records at one stride)."""
        return self._stride

    # --- reading -----------------------------------------------------------------------
    def align(self, n: int) -> None:
        if self._pos is None:
            self._off = _aligned(self._off - self._base, n) + self._base
        else:
            self._pos = self._bases + _aligned(self._pos - self._bases, n)

    def take(self, dtype: str, size: int, count: int = 1) -> np.ndarray:
        """The next field, ``count`` primitives of ``size`` bytes (``dtype``, e.g. ``<f8``)
        after aligning to ``size``: an array of shape ``(records, count)``."""
        self.align(size)
        width = size * count
        if self._pos is not None:
            if np.any(self._pos + width > self._ends):
                raise CdrError("message too short for its type")
            values = self._buf[self._pos[:, None] + np.arange(width)].view(dtype)
            self._pos = self._pos + width
            return values
        a = self._off
        if a + width > self._stride:
            raise CdrError("message too short for its type")
        self._off = a + width
        if self._messages is not None:
            b = a + width
            return np.frombuffer(b"".join([d[a:b] for d in self._messages]),
                                 dtype=dtype).reshape(self.count, count)
        return np.ndarray((self.count, count), dtype=dtype, buffer=self._buf,
                          offset=self._first + a, strides=(self._stride, size))

    def skip(self, size: int, count: int = 1) -> None:
        """Step over ``count`` primitives of ``size`` bytes without reading them."""
        self.align(size)
        if self._pos is not None:
            self._pos = self._pos + size * count
            if np.any(self._pos > self._ends):
                raise CdrError("message too short for its type")
        else:
            self._off += size * count
            if self._off > self._stride:
                raise CdrError("message too short for its type")

    def _string_lengths(self) -> np.ndarray:
        if self._messages is not None:      # one length for all: the first message's says
            self.align(4)
            a = self._off
            if a + 4 > self._stride:
                raise CdrError("message too short for its type")
            self._off = a + 4
            return np.array([int.from_bytes(self._messages[0][a:a + 4], "little")],
                            dtype=np.int64)
        return self.take("<u4", 4)[:, 0].astype(np.int64)

    def skip_string(self) -> None:
        """Step over a string (its ``uint32`` length, counting the NUL, then its bytes)."""
        n = self._string_lengths()
        if self._pos is not None:
            self._pos = self._pos + n
            if np.any(self._pos > self._ends):
                raise CdrError("string runs past the message")
            return
        if np.any(n != n[0]):
            raise CdrError("strings of different lengths: the records differ in layout")
        self._off += int(n[0])
        if self._off > self._stride:
            raise CdrError("string runs past the message")

    def string(self) -> str:
        """The next field of a single record, a string (UTF-8, without its NUL)."""
        if self.count != 1 or self._buf is None or self._pos is not None:
            raise CdrError("strings are read from a single record")
        n = int(self._string_lengths()[0])
        a = self._first + self._off
        self.skip(1, n)
        try:
            return bytes(self._buf[a:a + max(n - 1, 0)]).decode("utf-8")
        except UnicodeDecodeError as err:
            raise CdrError(f"string is not UTF-8: {err}") from err

    def stamp(self) -> np.ndarray:
        """``std_msgs/Header``: its stamp as int64 ns; the frame id is stepped over."""
        sec = self.take("<i4", 4)[:, 0].astype(np.int64)
        nsec = self.take("<u4", 4)[:, 0].astype(np.int64)
        self.skip_string()
        return sec * 1_000_000_000 + nsec

    @property
    def per_record(self) -> bool:
        """Whether positions are kept per record (messages of different lengths)."""
        return self._pos is not None


__all__ = ["CdrError", "CdrRecords"]
