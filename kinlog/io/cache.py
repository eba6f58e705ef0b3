"""A process-level cache of decoded series, so a run decodes each file at most once.

A pipeline run reads the same files many times (``aligned.mcap`` by fuse, the three baseline
fuses and the report). While a run is under way (``active()``, entered by the runner, which
holds the session's lock: nobody rewrites its files meanwhile), ``kinlog.io.reader``'s
whole-file readers keep what they decode here,
keyed by the file's identity (``kinlog.io.integrity.file_key``: path, size, mtime, inode; a
file replaced or rewritten is a new key, so it is read again) and the channel; ``McapOut``
seeds it with the series it has just written once the file is renamed into place, so the next
step does not read the file at all. Values are shared: their arrays are read-only. Outside a
run (a single command, a library call) nothing is kept and readers return arrays of their own.

The cache is bounded in bytes (``KINLOG_CACHE_MB``, default 256; 0 turns it off): the least
recently used entries go first, and a series larger than a quarter of the bound is not kept.
A long session's series do not fit, and its stages read time windows, which bypass the cache.
"""

from __future__ import annotations

import dataclasses
import os
from collections import OrderedDict
from collections.abc import Hashable, Iterator
from contextlib import contextmanager
from typing import Any

FileKey = tuple[str, int, int, int]  # kinlog.io.integrity.file_key


def _limit_from_env() -> int:
    try:
        return max(0, int(float(os.environ.get("KINLOG_CACHE_MB", "256")) * (1 << 20)))
    except ValueError:
        return 256 << 20


class SeriesCache:
    """Decoded values by (file key, what): least recently used first out, ``limit`` bytes at most."""

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self.enabled = False  # only while a run is under way (``active``)
        self._entries: OrderedDict[tuple[FileKey, Hashable], tuple[Any, int]] = OrderedDict()
        self.bytes = 0
        self.hits = 0
        self.misses = 0

    @property
    def entry_limit(self) -> int:
        """The largest value kept, in bytes (a quarter of the bound)."""
        return self.limit // 4

    def get(self, key: FileKey, what: Hashable) -> Any:
        """The value stored for ``what`` of the file ``key``, or None (always None outside a run)."""
        if not self.enabled:
            return None
        hit = self._entries.get((key, what))
        if hit is None:
            self.misses += 1
            return None
        self._entries.move_to_end((key, what))
        self.hits += 1
        return hit[0]

    def put(self, key: FileKey, what: Hashable, value: Any) -> Any:
        """Keep ``value`` (made read-only, ``freeze``) unless it is larger than ``entry_limit``;
        entries of older versions of the same path go. Returns the frozen value (outside a run:
        ``value`` as it is, not kept)."""
        if not self.enabled:
            return value
        value = freeze(value)
        size = nbytes(value)
        if size > self.entry_limit:
            return value
        self._drop(lambda k: k[0][0] == key[0] and k[0] != key)  # an older version of the file
        old = self._entries.pop((key, what), None)
        if old is not None:
            self.bytes -= old[1]
        self._entries[(key, what)] = (value, size)
        self.bytes += size
        while self.bytes > self.limit and self._entries:
            _, (_, s) = self._entries.popitem(last=False)
            self.bytes -= s
        return value

    def entries(self) -> list[tuple[tuple[FileKey, Hashable], Any]]:
        """((file key, what), value) of every entry, least recently used first (a forked worker
        of ``kinlog.pipeline.parallel`` hands the ones it added back to the runner, which
        ``put``s them)."""
        return [(k, v) for k, (v, _) in self._entries.items()]

    def forget(self, path: str) -> None:
        """Drop every entry of the file at ``path`` (resolved, as in ``file_key``)."""
        self._drop(lambda k: k[0][0] == path)

    def clear(self) -> None:
        self._entries.clear()
        self.bytes = self.hits = self.misses = 0

    def __len__(self) -> int:
        return len(self._entries)

    def _drop(self, match: Any) -> None:
        for k in [k for k in self._entries if match(k)]:
            self.bytes -= self._entries.pop(k)[1]


CACHE = SeriesCache(_limit_from_env())


@contextmanager
def active() -> Iterator[SeriesCache]:
    """Keep and hand over decoded series while the block runs (a pipeline run); when the
    outermost block ends the cache is emptied (its memory is the run's, not the process's)."""
    outer = not CACHE.enabled
    CACHE.enabled = True
    try:
        yield CACHE
    finally:
        if outer:
            CACHE.enabled = False
            CACHE.clear()


def freeze(value: Any) -> Any:
    """Make every numpy array inside ``value`` (dataclass fields, dicts, lists, tuples) read-only;
    returns ``value``."""
    for a in _arrays(value):
        a.setflags(write=False)
    return value


def nbytes(value: Any) -> int:
    """Bytes of the numpy arrays inside ``value``."""
    return sum(int(a.nbytes) for a in _arrays(value))


def _arrays(value: Any) -> list[Any]:
    from kinlog.joints import JointSet  # here: the cache module is imported by a no-op run, numpy is not

    out: list[Any] = []
    stack = [value]
    while stack:
        v = stack.pop()
        if isinstance(v, (str, int, float, JointSet)) or v is None:  # no array inside (a joint set: 100 names)
            continue
        if hasattr(v, "setflags") and hasattr(v, "nbytes"):
            out.append(v)
        elif dataclasses.is_dataclass(v) and not isinstance(v, type):
            stack.extend(getattr(v, f.name) for f in dataclasses.fields(v))
        elif isinstance(v, dict):
            stack.extend(v.values())
        elif isinstance(v, (list, tuple)):
            stack.extend(v)
    return out
