"""The spinning LiDAR: :class:`SensorModel` (beams, columns, timing, noise) and the presets ``hdl64e``, ``vlp16``,
``os1-64``.

The sensor fires every ring of one azimuth column at once, column after column while it spins, so each column has
its own time and its own sensor pose (:meth:`SensorModel.column_offsets`).
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from icpslam.config import Config
from icpslam.config import field as cfield
from icpslam.errors import ConfigError

FloatArray = NDArray[np.float64]
SensorName = Literal["hdl64e", "vlp16", "os1-64"]


class SensorModel(Config):
    """A spinning multi-beam LiDAR: ``rings`` beams fired together per azimuth column, ``columns`` per turn."""

    name: str = cfield("custom", "Sensor name")
    rings: int = cfield(64, "Number of beams (rings); ring 0 is the lowest", "beams", ge=1, le=512)
    elevation_min_deg: float = cfield(-24.8, "Elevation of the lowest beam", "deg", ge=-90, le=90)
    elevation_max_deg: float = cfield(2.0, "Elevation of the highest beam", "deg", ge=-90, le=90)
    elevation_split_deg: float | None = cfield(
        None, "Two beam blocks: the lower half of the rings spans min..split, the upper half split..max", "deg",
        ge=-90, le=90,
    )  # fmt: skip
    columns: int = cfield(2083, "Azimuth columns per revolution (360 deg / azimuth step)", "columns", ge=8)
    rate_hz: float = cfield(10.0, "Revolutions per second (one sweep = one frame)", "Hz", gt=0, le=100)
    range_min: float = cfield(0.9, "Returns closer than this are discarded", "m", ge=0)
    range_max: float = cfield(120.0, "Maximum range for a target of reflectivity reflectivity_ref", "m", gt=0)
    reflectivity_ref: float = cfield(0.8, "Reflectivity at which range_max is reached", "-", gt=0, le=1)
    range_noise_std: float = cfield(0.02, "Standard deviation of the Gaussian range noise", "m", ge=0, le=100)
    dropout_prob: float = cfield(0.005, "Probability that a return is lost at random", "-", ge=0, le=1)
    grazing_cos_min: float = cfield(
        0.02, "No return when the cosine of the incidence angle is below this", "-", ge=0, lt=1
    )
    intensity_noise_std: float = cfield(0.02, "Standard deviation of the intensity noise", "-", ge=0)
    mount_height: float = cfield(1.73, "Sensor height above the ground along the vehicle's z axis", "m", ge=0)
    clockwise: bool = cfield(True, "Spin direction seen from above (Velodyne and Ouster spin clockwise)")
    start_azimuth_deg: float = cfield(
        180.0, "Azimuth of the first column of a sweep (180 = behind)", "deg", ge=-360, le=360
    )
    stamp_at: Literal["start", "middle", "end"] = cfield(
        "start", "Which instant of the sweep the frame stamp (and its ground-truth pose) refers to"
    )
    cone_deg: float | None = cfield(
        None,
        "Only rays within half this angle of the sensor's +x axis return: a forward-looking sensor with a circular "
        "field of view (a Livox Avia's is about 70 deg); None: the whole spin",
        "deg",
        gt=0,
        le=180,
    )

    def derived(self) -> dict[str, Any]:
        return {
            "rays_per_frame": self.rings * self.columns,
            "azimuth_step_deg": 360.0 / self.columns,
            "sweep_duration_s": 1.0 / self.rate_hz,
        }

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz

    def elevations(self) -> FloatArray:
        """(rings,) beam elevations in radians, ascending (ring 0 lowest)."""
        lo, hi = self.elevation_min_deg, self.elevation_max_deg
        if hi < lo:
            raise ConfigError(f"SensorModel {self.name}: elevation_max_deg {hi} < elevation_min_deg {lo}")
        if self.rings == 1:
            return np.deg2rad(np.array([lo]))
        if self.elevation_split_deg is None:
            return np.deg2rad(np.linspace(lo, hi, self.rings))
        k = self.rings // 2
        split = self.elevation_split_deg
        if not lo <= split <= hi:
            raise ConfigError(f"SensorModel {self.name}: elevation_split_deg {split} outside [{lo}, {hi}]")
        # Two blocks like the HDL-64E: a coarser lower block ending just below the split, a finer upper block.
        lower = np.linspace(lo, split, k, endpoint=False)
        upper = np.linspace(split, hi, self.rings - k)
        return np.deg2rad(np.concatenate([lower, upper]))

    def azimuths(self) -> FloatArray:
        """(columns,) azimuth of each column in the sensor frame (rad), in firing order."""
        step = 2.0 * np.pi / self.columns
        sign = -1.0 if self.clockwise else 1.0
        return np.deg2rad(self.start_azimuth_deg) + sign * step * np.arange(self.columns)

    def column_offsets(self) -> FloatArray:
        """(columns,) firing time of each column relative to the frame stamp (s)."""
        frac = np.arange(self.columns) / self.columns
        shift = {"start": 0.0, "middle": 0.5, "end": (self.columns - 1) / self.columns}[self.stamp_at]
        return (frac - shift) * self.period

    def directions(self) -> FloatArray:
        """(rings, columns, 3) unit ray directions in the sensor frame."""
        el = self.elevations()[:, None]
        az = self.azimuths()[None, :]
        return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el) * np.ones_like(az)], -1)

    def in_cone(self) -> NDArray[np.bool_] | None:
        """(rings * columns,) which rays (ring-major) lie inside ``cone_deg``; None without a cone."""
        if self.cone_deg is None:
            return None
        x = self.directions().reshape(-1, 3)[:, 0]
        return np.asarray(x >= np.cos(np.radians(self.cone_deg / 2.0)))


SENSOR_PRESETS: dict[str, SensorModel] = {
    # Velodyne HDL-64E (KITTI): +2.0 .. -24.8 deg in two blocks of 32 lasers (upper to about -8.3 deg). At
    # 10 Hz the azimuth step is about 0.17 deg (the datasheet's 0.09 deg holds at 5 Hz): 2083 columns make
    # 133k rays per sweep. KITTI's sensor sits 1.73 m above the road.
    "hdl64e": SensorModel(
        name="hdl64e",
        rings=64,
        elevation_min_deg=-24.8,
        elevation_max_deg=2.0,
        elevation_split_deg=-8.33,
        columns=2083,
        range_max=120.0,
        range_noise_std=0.02,
        mount_height=1.73,
    ),
    # Velodyne VLP-16: 16 beams, -15 .. +15 deg every 2 deg, 0.2 deg at 10 Hz, 100 m, +-3 cm.
    "vlp16": SensorModel(
        name="vlp16",
        rings=16,
        elevation_min_deg=-15.0,
        elevation_max_deg=15.0,
        columns=1800,
        range_max=100.0,
        range_noise_std=0.03,
        range_min=0.5,
        mount_height=1.2,
    ),
    # Ouster OS1-64: 64 beams over 45 deg (+-22.5), 1024 columns at 10 Hz, 120 m.
    "os1-64": SensorModel(
        name="os1-64",
        rings=64,
        elevation_min_deg=-22.5,
        elevation_max_deg=22.5,
        columns=1024,
        range_max=120.0,
        range_noise_std=0.03,
        range_min=0.5,
        mount_height=1.5,
    ),
}


def sensor_preset(name: str, **changes: Any) -> SensorModel:
    """A sensor preset by name (``hdl64e``, ``vlp16``, ``os1-64``), optionally with fields changed."""
    key = name.lower().replace("_", "-")
    key = {"hdl-64e": "hdl64e", "vlp-16": "vlp16", "os1": "os1-64", "os164": "os1-64"}.get(key, key)
    if key not in SENSOR_PRESETS:
        raise ConfigError(f"unknown sensor preset {name!r}; known: {sorted(SENSOR_PRESETS)}")
    base = SENSOR_PRESETS[key]
    return base.replace(**changes) if changes else base
