"""The smooth relief under a synthetic world (gentle in town, a few metres in the country)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Terrain:
    """Smooth relief: a sum of plane waves, z = Σ a_i sin(k_i · p + φ_i) metres.

    Attributes: wave vectors ``k`` (W, 2) in rad/m, amplitudes ``amp`` (W,) m, phases ``phase`` (W,) rad.
    """

    k: np.ndarray
    amp: np.ndarray
    phase: np.ndarray

    @staticmethod
    def random(rng: np.random.Generator, relief_m: float, wavelength_m: tuple[float, float]) -> Terrain:
        """Six waves of wavelengths in ``wavelength_m`` (m), scaled to an overall 1-σ of ≈ ``relief_m`` (m)."""
        n = 6
        lam = rng.uniform(*wavelength_m, n)
        ang = rng.uniform(0, 2 * np.pi, n)
        k = (2 * np.pi / lam)[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        amp = rng.uniform(0.3, 1.0, n)
        amp *= relief_m / np.sqrt(0.5 * np.sum(amp**2))  # overall std ≈ relief_m
        return Terrain(k=k, amp=amp, phase=rng.uniform(0, 2 * np.pi, n))

    def height(self, x: float | np.ndarray, y: float | np.ndarray) -> np.ndarray:
        """Terrain height (m) at local (x, y) (any matching shapes)."""
        x = np.asarray(x, np.float64)
        y = np.asarray(y, np.float64)
        z = np.zeros(np.broadcast(x, y).shape)
        for (kx, ky), a, p in zip(self.k, self.amp, self.phase):
            z += a * np.sin(kx * x + ky * y + p)
        return z

    def height_grid(self, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        """Terrain on the grid ``ys`` (rows) × ``xs`` (columns) as float32, by sin(a + b) = sin a cos b + cos a sin b."""
        z = np.zeros((len(ys), len(xs)))
        for (kx, ky), a, p in zip(self.k, self.amp, self.phase):
            ax, ay = kx * np.asarray(xs) + p, ky * np.asarray(ys)
            z += a * (np.outer(np.cos(ay), np.sin(ax)) + np.outer(np.sin(ay), np.cos(ax)))
        return z.astype(np.float32)

    def gradient(self, x: float | np.ndarray, y: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(dz/dx, dz/dy) (m/m) at local (x, y)."""
        x = np.asarray(x, np.float64)
        y = np.asarray(y, np.float64)
        gx = np.zeros(np.broadcast(x, y).shape)
        gy = np.zeros_like(gx)
        for (kx, ky), a, p in zip(self.k, self.amp, self.phase):
            c = a * np.cos(kx * x + ky * y + p)
            gx += kx * c
            gy += ky * c
        return gx, gy


def flat_terrain() -> Terrain:
    """No relief at all (z = 0 everywhere)."""
    return Terrain(k=np.zeros((0, 2)), amp=np.zeros(0), phase=np.zeros(0))


def terrain_for(profile: str, seed: int) -> Terrain:
    """The relief of a world: ≈ 0.6 m over 250–900 m in town ("urban"), ≈ 1.6 m over 150–700 m otherwise."""
    rng = np.random.default_rng([seed, 5])
    if profile == "urban":
        return Terrain.random(rng, relief_m=0.6, wavelength_m=(250.0, 900.0))
    return Terrain.random(rng, relief_m=1.6, wavelength_m=(150.0, 700.0))
