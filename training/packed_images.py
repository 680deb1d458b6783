"""Binary image observations held eight pixels per byte.

Why: the BEV (5 x 64 x 64 uint8, every value 0 or 255) is ~90 % of a dataset in memory, ~7 MB of an episode's
~7.5 MB; a 24 GB machine ran out of memory loading 2,350 episodes. The trainer reads a batch at a time, so
unpacking just the rows it asks for costs little (one `np.unpackbits` per batch) and the same machine holds
about five times as many episodes. Rows come back exactly as recorded: indexing gives the same uint8 array the
dense copy would.
"""

from __future__ import annotations

import math

import numpy as np

ON = 255
"""The one non-zero value a packable image holds (the BEV's channels are 0/255)."""


class PackedBinaryImages:
    """[N, *shape] uint8 images of 0/ON values, stored as bits; indexing unpacks the rows asked for.

    Behaves like the dense array where the trainer uses one: `shape`, `dtype`, `len`, and `[index]` with an
    int, a slice, an index array or a boolean mask (on the first axis) give what the dense array would."""

    def __init__(self, rows: int, shape: tuple[int, ...]):
        self.image_shape = tuple(int(s) for s in shape)
        self._pixels = math.prod(self.image_shape)
        self._bits = np.zeros((int(rows), (self._pixels + 7) // 8), dtype=np.uint8)

    @property
    def shape(self) -> tuple[int, ...]:
        return (len(self._bits), *self.image_shape)

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(np.uint8)

    @property
    def nbytes(self) -> int:
        return int(self._bits.nbytes)

    def __len__(self) -> int:
        return len(self._bits)

    def store(self, start: int, values: np.ndarray) -> bool:
        """Write rows start.. from dense uint8 images; False (nothing written) when a value is neither 0 nor ON,
        which bits cannot hold."""
        flat = values.reshape(len(values), self._pixels)
        on = flat == ON
        if values.dtype != np.uint8 or not (on | (flat == 0)).all():
            return False
        self._bits[start:start + len(values)] = np.packbits(on, axis=1)
        return True

    def __getitem__(self, index) -> np.ndarray:
        if isinstance(index, tuple):
            raise TypeError("PackedBinaryImages indexes rows only (one index on the first axis)")
        bits = self._bits[index]
        pixels = np.unpackbits(bits, axis=-1, count=self._pixels)
        pixels *= ON
        return pixels.reshape(bits.shape[:-1] + self.image_shape)

    def dense(self) -> np.ndarray:
        """Every row as one dense uint8 array (the loader's way out when an episode's images are not binary)."""
        return self[:]
