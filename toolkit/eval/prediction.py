"""The prediction type every predictor returns, learned or not."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Prediction:
    """Multimodal trajectory predictions for a batch.

    Attributes:
        modes: (B, K, T, 2) float ego metres (x right, y forward), near → far.
        probs: (B, K) mode probabilities (rows sum to 1); they rank the modes for top-k metrics.
    """

    modes: np.ndarray
    probs: np.ndarray

    def __post_init__(self) -> None:
        self.modes = np.asarray(self.modes, dtype=np.float64)
        self.probs = np.asarray(self.probs, dtype=np.float64)
        if self.modes.ndim != 4 or self.modes.shape[-1] != 2:
            raise ValueError(f"modes must be (B, K, T, 2), got {self.modes.shape}")
        if self.probs.shape != self.modes.shape[:2]:
            raise ValueError(f"probs must be (B, K) = {self.modes.shape[:2]}, got {self.probs.shape}")

    @classmethod
    def single(cls, traj: np.ndarray) -> Prediction:
        """One mode with probability 1 from (B, T, 2)."""
        traj = np.asarray(traj)
        return cls(traj[:, None], np.ones((len(traj), 1)))

    def __len__(self) -> int:
        return len(self.modes)
