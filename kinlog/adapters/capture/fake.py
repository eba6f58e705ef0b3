"""A fake body-tracking device that replays a recording's frames at a fixed rate (for tests)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO

import numpy as np

from kinlog.adapters.capture import FrameSample
from kinlog.errors import DeviceError, ParameterError
from kinlog.types import RawBodies, SensorInfo


class FakeDevice:
    """Replays one sensor of a RawBodies (or of a raw ``.mcap``) as if it were a live sensor.

    Device timestamps are the replay's own device timestamps, shifted to start at 0 (and
    continued by whole replay lengths when looping); host timestamps are the host clock
    (``time.time_ns()``) when each frame is handed out, as a real driver's would be.

    Args:
        sensor: the name the captured stream gets.
        raw: the frames to replay; or ``replay``: a raw ``.mcap`` to take them from.
        replay_sensor: which sensor of ``replay`` (default: its first).
        rate_hz: replay rate (frames per second of host time).
        loop: start over at the end instead of stopping.
        realtime: pace frames at ``rate_hz`` (False: as fast as possible).
        log_path: a sidecar text file, one line ``index device_t_ns host_t_ns`` per frame handed
            out, flushed at once: the device's own account of what it produced.
    """

    def __init__(self, sensor: str = "kinect1", raw: RawBodies | None = None, replay: str | Path | None = None,
                 replay_sensor: str | None = None, rate_hz: float = 30.0, loop: bool = False,
                 realtime: bool = True, log_path: str | Path | None = None) -> None:
        if rate_hz <= 0:
            raise ParameterError(f"fake device: rate_hz must be > 0, got {rate_hz}")
        if (raw is None) == (replay is None):
            raise ParameterError("fake device: give exactly one of raw or replay (--replay FILE)")
        self._raw = raw
        self._replay = Path(replay) if replay is not None else None
        self._replay_sensor = replay_sensor
        self.rate_hz = float(rate_hz)
        self.loop = loop
        self.realtime = realtime
        self.log_path = Path(log_path) if log_path is not None else None
        self._log: IO[str] | None = None
        self.info = SensorInfo(sensor=sensor, model="fake", nominal_rate_hz=self.rate_hz,
                               source=f"fake:{self._replay.name if self._replay else 'memory'}")

    def open(self) -> None:
        if self._raw is None:
            from kinlog.io import read_raw

            assert self._replay is not None
            raws = read_raw(self._replay)
            name = self._replay_sensor or next(iter(raws))
            if name not in raws:
                raise ParameterError(f"{self._replay}: no sensor {name!r} to replay (has {', '.join(raws)})")
            self._raw = raws[name]
        if self._raw.n_frames == 0:
            raise DeviceError("fake device: the replay has no frames")
        js = self._raw.joint_set
        self.info = SensorInfo(sensor=self.info.sensor, model="fake", nominal_rate_hz=self.rate_hz,
                               joint_set=js, source=self.info.source)
        if self.log_path is not None:
            self._log = open(self.log_path, "w", buffering=1)  # noqa: SIM115 - closed by close()

    def frames(self) -> Iterator[FrameSample]:
        raw = self._raw
        if raw is None:
            raise DeviceError("fake device: frames() before open()")
        n = raw.n_frames
        dev0 = int(raw.device_t_ns[0])
        span = int(raw.device_t_ns[-1]) - dev0 + int(round(1e9 / self.rate_hz))
        start = time.monotonic()
        k = 0
        while True:
            i = k % n
            if k and i == 0 and not self.loop:
                return
            if self.realtime:
                wait = start + k / self.rate_hz - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
            dev = int(raw.device_t_ns[i]) - dev0 + (k // n) * span
            host = time.time_ns()
            bodies = [(int(raw.body_id[i, b]), np.array(raw.positions[i, b]), np.array(raw.state[i, b]))
                      for b in range(int(raw.body_count[i]))]
            if self._log is not None:
                self._log.write(f"{k} {dev} {host}\n")
            yield dev, host, bodies
            k += 1

    def close(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None


def read_fake_log(path: str | Path) -> np.ndarray:
    """The sidecar log of a FakeDevice: int64 (n, 3) rows (index, device_t_ns, host_t_ns).

    A last line cut short by a kill is ignored.
    """
    rows = []
    for line in Path(path).read_text().splitlines():
        parts = line.split()
        if len(parts) == 3 and all(p.isdigit() for p in parts):
            rows.append([int(p) for p in parts])
    return np.array(rows, dtype=np.int64).reshape(-1, 3)
