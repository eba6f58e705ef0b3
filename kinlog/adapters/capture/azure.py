"""Azure Kinect live capture through ``pykinect_azure`` (optional extra ``kinlog[azure]``).

Needs the Azure Kinect Sensor SDK and Body Tracking SDK installed on the PC, and the PyPI
package ``pykinect_azure``. Positions come in millimetres in the depth camera frame (x right,
y down, z forward); they are turned into kinlog's convention exactly as the JSON importer
does (``kinlog.adapters.azure_json.AXES``, / 1000). Untested without hardware.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Iterator
from typing import Any

import numpy as np

from kinlog.adapters.azure_json import AXES, CONFIDENCE_TO_STATE
from kinlog.adapters.capture import FrameSample
from kinlog.errors import DeviceError
from kinlog.joints import AZURE_KINECT
from kinlog.types import SensorInfo

INSTALL_HINT = ("install the Azure Kinect Sensor SDK and Body Tracking SDK, then "
                "`pip install 'kinlog[azure]'` (PyPI package pykinect_azure)")
_CONF = ("NONE", "LOW", "MEDIUM", "HIGH")


class AzureDevice:
    """One Azure Kinect with body tracking. Raises DeviceError from ``open()`` without the SDK."""

    def __init__(self, sensor: str = "kinect1", device_index: int = 0) -> None:
        self.device_index = device_index
        self.info = SensorInfo(sensor=sensor, model="azure_kinect", nominal_rate_hz=30.0,
                               joint_set=AZURE_KINECT, source=f"azure:{device_index}")
        self._k: Any = None
        self._device: Any = None
        self._tracker: Any = None

    def open(self) -> None:
        try:
            k = importlib.import_module("pykinect_azure")
        except ImportError as err:
            raise DeviceError(f"--device azure: pykinect_azure is not importable ({err}); {INSTALL_HINT}") from err
        try:
            k.initialize_libraries(track_body=True)
            cfg = k.default_configuration
            cfg.color_resolution = k.K4A_COLOR_RESOLUTION_OFF
            cfg.depth_mode = k.K4A_DEPTH_MODE_NFOV_UNBINNED
            self._device = k.start_device(device_index=self.device_index, config=cfg)
            self._tracker = k.start_body_tracker()
        except Exception as err:  # the SDK raises plain Exceptions; name the device and stop
            msg = f"--device azure: cannot start device {self.device_index} ({err}); {INSTALL_HINT}"
            raise DeviceError(msg) from err
        self._k = k

    def frames(self) -> Iterator[FrameSample]:
        if self._tracker is None:
            raise DeviceError("--device azure: frames() before open()")
        nj = len(AZURE_KINECT)
        while True:
            self._device.update()
            bf = self._tracker.update()
            host = time.time_ns()
            dev = int(bf.get_device_timestamp_usec()) * 1000
            bodies = []
            for b in range(int(bf.get_num_bodies())):
                sk = bf.get_body_skeleton(b)
                p = np.array([[sk.joints[j].position.xyz.x, sk.joints[j].position.xyz.y,
                               sk.joints[j].position.xyz.z] for j in range(nj)], dtype=np.float64)
                st = np.array([CONFIDENCE_TO_STATE[_CONF[min(int(sk.joints[j].confidence_level), 3)]]
                               for j in range(nj)], dtype=np.uint8)
                bodies.append((int(bf.get_body_id(b)), p * AXES / 1000.0, st))
            yield dev, host, bodies

    def close(self) -> None:
        for obj in (self._tracker, self._device):
            stop = getattr(obj, "destroy", None) or getattr(obj, "close", None)
            if callable(stop):
                stop()
        self._tracker = self._device = None
