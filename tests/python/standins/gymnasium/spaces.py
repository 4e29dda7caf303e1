"""gymnasium.spaces, as far as rpgpe reads it (the stand-in package's doc)."""

from __future__ import annotations

from typing import Any, Optional

import numpy as np


class Box:
    def __init__(self, low: Any, high: Any, shape: Optional[tuple[int, ...]] = None,
                 dtype: Any = np.float64) -> None:
        if shape is not None:
            low, high = np.full(shape, low, dtype=dtype), np.full(shape, high, dtype=dtype)
        self.low, self.high = np.asarray(low, dtype=dtype), np.asarray(high, dtype=dtype)
        self.shape = self.low.shape
        self.dtype = dtype


class Discrete:
    def __init__(self, n: int, start: int = 0) -> None:
        self.n, self.start = int(n), int(start)
        self.shape = ()
