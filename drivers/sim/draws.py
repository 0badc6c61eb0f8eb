"""Random draws taken from pre-drawn blocks: one numpy call per few thousand values.

A twin or the physics needs a handful of values per step; asking numpy for each costs
several microseconds of call overhead, which at 50x real time is most of a step.
"""

from __future__ import annotations

import numpy as np


class DrawPool:
    """Standard normal and uniform [0, 1) values from one generator, reproducibly."""

    def __init__(self, rng: np.random.Generator, block: int = 4096) -> None:
        self._rng = rng
        self._block = block
        # kept as lists of Python floats: the same values, cheaper to take one at a time
        self._normals: list[float] = rng.standard_normal(block).tolist()
        self._uniforms: list[float] = rng.random(block).tolist()
        self._n = 0
        self._u = 0

    def normal(self, mean: float = 0.0, std: float = 1.0) -> float:
        if self._n == self._block:
            self._normals, self._n = self._rng.standard_normal(self._block).tolist(), 0
        value = self._normals[self._n]
        self._n += 1
        return mean + std * value

    def uniform(self) -> float:
        if self._u == self._block:
            self._uniforms, self._u = self._rng.random(self._block).tolist(), 0
        value = self._uniforms[self._u]
        self._u += 1
        return value


class NormalPool:
    """``rng.normal(mean, std)`` one value at a time, the same values, from blocks.

    numpy's scalar ``normal(loc, scale)`` is ``loc + scale * z`` with ``z`` the
    generator's next standard normal, and ``standard_normal(n)`` gives the next ``n`` of
    them in order: so for a generator that nothing else draws from, the pool returns
    exactly what the scalar calls would have, without numpy's per-call overhead.
    """

    def __init__(self, rng: np.random.Generator, block: int = 1024) -> None:
        self._rng = rng
        self._block = block
        self._values: list[float] = []
        self._next = 0

    def normal(self, mean: float, std: float) -> float:
        if self._next == len(self._values):
            self._values, self._next = self._rng.standard_normal(self._block).tolist(), 0
        value = self._values[self._next]
        self._next += 1
        return mean + std * value
