"""The ground: a heightfield z = h(x, y) as a sum of plane waves (a smooth relief and a roughness), with its
gradient, and a local copy evaluated with float32 sines for the ray caster."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Terrain:
    """Heightfield z = base + sum_k a_k sin(kx_k x + ky_k y + phi_k): a smooth part and a roughness part."""

    amp: FloatArray
    kx: FloatArray
    ky: FloatArray
    phase: FloatArray
    n_smooth: int
    base: float = 0.0

    @staticmethod
    def random(
        rng: np.random.Generator,
        relief: float,
        wavelength: tuple[float, float],
        roughness: float,
        rough_wavelength: tuple[float, float] = (2.0, 6.0),
        n_smooth: int = 4,
        n_rough: int = 3,
    ) -> Terrain:
        """Random relief (total amplitude ``relief`` m) and roughness (total ``roughness`` m)."""

        def waves(n: int, total: float, lam: tuple[float, float]) -> tuple[FloatArray, ...]:
            if n == 0 or total <= 0:
                return (np.zeros(0),) * 4
            a = rng.uniform(0.5, 1.0, n)
            a *= total / a.sum()
            L = rng.uniform(lam[0], lam[1], n)
            th = rng.uniform(0, np.pi, n)
            k = 2 * np.pi / L
            return a, k * np.cos(th), k * np.sin(th), rng.uniform(0, 2 * np.pi, n)

        s = waves(n_smooth, relief, wavelength)
        r = waves(n_rough, roughness, rough_wavelength)
        return Terrain(
            amp=np.concatenate([s[0], r[0]]),
            kx=np.concatenate([s[1], r[1]]),
            ky=np.concatenate([s[2], r[2]]),
            phase=np.concatenate([s[3], r[3]]),
            n_smooth=int(s[0].size),
        )

    def _terms(self, smooth: bool) -> slice:
        return slice(0, self.n_smooth) if smooth else slice(0, self.amp.size)

    def height(self, x: FloatArray, y: FloatArray, smooth: bool = False) -> FloatArray:
        sl = self._terms(smooth)
        z = np.full(np.shape(x), self.base, dtype=float)
        for a, kx, ky, ph in zip(self.amp[sl], self.kx[sl], self.ky[sl], self.phase[sl], strict=True):
            z += a * np.sin(kx * x + ky * y + ph)
        return z

    def height_and_gradient(
        self, x: FloatArray, y: FloatArray, smooth: bool = False
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        sl = self._terms(smooth)
        z = np.full(np.shape(x), self.base, dtype=float)
        gx = np.zeros(np.shape(x))
        gy = np.zeros(np.shape(x))
        for a, kx, ky, ph in zip(self.amp[sl], self.kx[sl], self.ky[sl], self.phase[sl], strict=True):
            arg = kx * x + ky * y + ph
            z += a * np.sin(arg)
            c = a * np.cos(arg)
            gx += kx * c
            gy += ky * c
        return z, gx, gy

    def local(self, x0: float, y0: float) -> LocalTerrain:
        """The same heightfield in coordinates relative to (x0, y0), evaluated with float32 sines (fast)."""
        ph = np.mod(self.kx * x0 + self.ky * y0 + self.phase, 2 * np.pi)
        return LocalTerrain(self, x0, y0, ph)

    @property
    def max_slope(self) -> float:
        """An upper bound of |grad h|."""
        return float(np.sum(np.abs(self.amp) * np.hypot(self.kx, self.ky)))


@dataclass(frozen=True)
class LocalTerrain:
    """A :class:`Terrain` around (x0, y0): h(x0 + u, y0 + v) with the phases shifted, so the sine arguments stay
    small and float32 sines (tens of times faster than float64 ones in numpy) keep |error| below 1e-6 m within a
    few hundred metres."""

    terrain: Terrain
    x0: float
    y0: float
    phase: FloatArray

    def height_and_gradient(
        self, u: FloatArray, v: FloatArray, smooth: bool = False, gradient: bool = True
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        t = self.terrain
        n = t.n_smooth if smooth else t.amp.size
        z = np.full(np.shape(u), t.base, dtype=float)
        gx = np.zeros(np.shape(u)) if gradient else z
        gy = np.zeros(np.shape(u)) if gradient else z
        for k in range(n):
            arg = (t.kx[k] * u + t.ky[k] * v + self.phase[k]).astype(np.float32)
            z += t.amp[k] * np.sin(arg)
            if gradient:
                c = t.amp[k] * np.cos(arg)
                gx += t.kx[k] * c
                gy += t.ky[k] * c
        return z, gx, gy
