"""Sum-of-Gaussians diffusion profiles for skin.

A profile is R(d) = sum_i w_i * G(v_i, d) per colour channel, with d the
distance along the surface in millimetres and v_i the variance of Gaussian i
in mm^2 (d'Eon & Luebke, GPU Gems 3, ch. 14).  Weights are stored normalised so
that each channel's weights sum to 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["DEON_SKIN", "Profile"]

CHANNELS = ("R", "G", "B")


@dataclass(frozen=True)
class Profile:
    """A diffusion profile: Gaussian variances (mm^2) and their RGB weights.

    ``variances_mm2`` has one entry per Gaussian; ``weights`` has one
    ``(w_R, w_G, w_B)`` row per Gaussian.  Raises ``ValueError`` for a
    non-positive or non-finite variance, a negative or non-finite weight, or a
    channel whose weights sum to 0.  Weights are normalised per channel.
    """

    variances_mm2: tuple[float, ...]
    weights: tuple[tuple[float, float, float], ...]
    name: str = "custom"

    def __post_init__(self):
        variances = np.asarray(self.variances_mm2, dtype=np.float64)
        weights = np.asarray(self.weights, dtype=np.float64)
        if variances.ndim != 1 or variances.size == 0:
            raise ValueError("a profile needs at least one Gaussian variance (mm^2)")
        if weights.shape != (variances.size, 3):
            raise ValueError(
                f"weights must have one (R, G, B) row per Gaussian: expected shape "
                f"({variances.size}, 3), got {weights.shape}"
            )
        bad = [float(v) for v in variances if not (math.isfinite(v) and v > 0)]
        if bad:
            raise ValueError(f"Gaussian variances must be positive and finite (mm^2), got {bad}")
        if not np.all(np.isfinite(weights)) or np.any(weights < 0):
            raise ValueError("profile weights must be finite and non-negative")
        sums = weights.sum(axis=0)
        for channel, total in zip(CHANNELS, sums):
            if total <= 0:
                raise ValueError(f"the {channel} channel's weights sum to 0: it would scatter no light")
        weights = weights / sums
        object.__setattr__(self, "variances_mm2", tuple(float(v) for v in variances))
        object.__setattr__(self, "weights", tuple(tuple(float(x) for x in row) for row in weights))

    @property
    def variance_array(self) -> np.ndarray:
        """Variances in mm^2, shape (n,)."""
        return np.array(self.variances_mm2, dtype=np.float64)

    @property
    def weight_array(self) -> np.ndarray:
        """Normalised weights, shape (n, 3)."""
        return np.array(self.weights, dtype=np.float64)

    @property
    def sigma_mm(self) -> np.ndarray:
        """Standard deviations in mm, shape (n,)."""
        return np.sqrt(self.variance_array)

    def per_axis_sigma_mm(self) -> np.ndarray:
        """Per-channel spread sqrt(sum_i w_i v_i) in mm, shape (3,)."""
        return np.sqrt(self.weight_array.T @ self.variance_array)

    def mean_distance_mm(self) -> np.ndarray:
        """Per-channel mean distance (mm) at which light leaves the surface, shape (3,).

        The mean of d under the 2-D profile, integral of d R(d) 2 pi d dd; a normalised Gaussian
        of variance v contributes sqrt(pi v / 2).  This is what Blender calls a subsurface
        "Radius" ("average distance that light scatters below the surface"), so it is the radius
        the Principled BSDF references are given (d'Eon skin: 1.12, 0.26, 0.17 mm).
        """
        return self.weight_array.T @ np.sqrt(np.pi * self.variance_array / 2.0)

    def radial(self, d_mm) -> np.ndarray:
        """The 2-D radial profile R(d) in 1/mm^2 at distances ``d_mm``, shape (..., 3)."""
        d = np.asarray(d_mm, dtype=np.float64)[..., None]
        v = self.variance_array
        g = np.exp(-(d * d) / (2 * v)) / (2 * np.pi * v)
        return g @ self.weight_array

    def to_dict(self) -> dict:
        return {"name": self.name, "variances_mm2": list(self.variances_mm2), "weights_rgb": [list(w) for w in self.weights]}

    @classmethod
    def from_dict(cls, data: dict) -> Profile:
        try:
            return cls(
                variances_mm2=tuple(data["variances_mm2"]),
                weights=tuple(tuple(w) for w in data["weights_rgb"]),
                name=str(data.get("name", "custom")),
            )
        except (KeyError, TypeError) as exc:
            raise ValueError(f"not a profile description: {exc}") from exc


#: d'Eon & Luebke's three-layer skin fit (GPU Gems 3, ch. 14): variances in mm^2.
DEON_SKIN = Profile(
    variances_mm2=(0.0064, 0.0484, 0.187, 0.567, 1.99, 7.41),
    weights=(
        (0.233, 0.455, 0.649),
        (0.100, 0.336, 0.344),
        (0.118, 0.198, 0.000),
        (0.113, 0.007, 0.007),
        (0.358, 0.004, 0.000),
        (0.078, 0.000, 0.000),
    ),
    name="deon_luebke_skin",
)
