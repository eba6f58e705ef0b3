"""Live capture: a ``Device`` protocol, vendor-SDK devices (optional extras), a fake replaying
device for tests, and a streaming MCAP writer that survives a kill (loses at most ~1 s)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Protocol, runtime_checkable

import numpy as np

from kinlog.types import SensorInfo

# One body of one frame: (tracking id, positions float64 (n_joints, 3) metres in the kinlog
# camera convention, tracking state uint8 (n_joints,)).
BodySample = tuple[int, np.ndarray, np.ndarray]
# One frame: (device timestamp ns, host timestamp ns, bodies).
FrameSample = tuple[int, int, list[BodySample]]


@runtime_checkable
class Device(Protocol):
    """A body-tracking sensor that yields frames as they arrive.

    ``info`` describes the sensor (name, model, joint set, nominal rate); ``open()`` starts it
    (raises DeviceError when the SDK or the sensor is missing); ``frames()`` yields
    ``(device_t_ns, host_t_ns, bodies)`` until the device stops; ``close()`` releases it.
    """

    info: SensorInfo

    def open(self) -> None: ...

    def frames(self) -> Iterator[FrameSample]: ...

    def close(self) -> None: ...


def make_device(kind: str, sensor: str = "kinect1", **options: object) -> Device:
    """A device by name: ``azure`` (pykinect_azure), ``kinect2`` (pykinect2) or ``fake``.

    Raises ParameterError for an unknown kind; DeviceError (from ``open()``) when the SDK is absent.
    """
    from kinlog.errors import ParameterError

    if kind == "azure":
        from kinlog.adapters.capture.azure import AzureDevice

        return AzureDevice(sensor=sensor, **options)  # type: ignore[arg-type]
    if kind == "kinect2":
        from kinlog.adapters.capture.kinect2 import Kinect2Device

        return Kinect2Device(sensor=sensor, **options)
    if kind == "fake":
        from kinlog.adapters.capture.fake import FakeDevice

        return FakeDevice(sensor=sensor, **options)  # type: ignore[arg-type]
    raise ParameterError(f"--device {kind!r}: expected azure, kinect2 or fake")


__all__ = ["BodySample", "Device", "FrameSample", "make_device"]
