"""Counter-based random numbers, bit for bit as rpgpe's C++ core draws them.

The independent reference (tests/python/test_numerics.py): the worker and rpgpe.train draw
with the C++ code itself, the extension rpgpe._core; this port, written apart, is what the
tests check that extension against (both must equal rpgpe-dump-numerics). The enums
(StreamId, Sampling) are used everywhere.

A line-for-line port of common/random.{h,cc} (Philox4x32-10, ``RandomStream``),
common/portable_math.{h,cc} (``portable_log``, ``portable_cos_sin_two_pi``:
+, -, *, /, sqrt and the exact frexp/floor only) and the samplers of
common/search_distribution.cc (``sample_noise``, ``sample_theta``). Change both
or neither.

Why it is exact: Python floats are IEEE-754 doubles whose + - * / and
``math.sqrt`` are correctly rounded and never fused, and ``math.frexp`` and
``math.floor`` are exact; the C++ side is compiled with ``-ffp-contract=off``.
Following the same sequence of operations therefore gives the same bits. The
numpy versions (``noise_block``) use numpy's float64 + - * / and sqrt only,
which are correctly rounded too; never numpy's log/cos/exp.

Every random number of a job is a pure function of (seed, iteration, index,
stream): ``RandomStream(seed, iteration, index, stream)``.
"""

from __future__ import annotations

import enum
import math
from typing import Optional

import numpy as np

__all__ = [
    "StreamId",
    "Sampling",
    "philox4x32",
    "RandomStream",
    "portable_log",
    "portable_cos_sin_two_pi",
    "sample_noise",
    "sample_theta",
    "noise_block",
    "normals",
]

_M32 = 0xFFFFFFFF
_M64 = 0xFFFFFFFFFFFFFFFF

_PHILOX_M0 = 0xD2511F53
_PHILOX_M1 = 0xCD9E8D57
_PHILOX_W0 = 0x9E3779B9
_PHILOX_W1 = 0xBB67AE85


class StreamId(enum.IntEnum):
    """Which independent sequence of a (seed, iteration, index) cell is drawn."""

    PARAMETER_NOISE = 0  # z of theta = eta + tau .* z for a training sample
    ROLLOUT = 1  # environment noise of a training rollout
    TEST_PARAMETER = 2  # z of a test episode's theta
    TEST_ROLLOUT = 3  # environment noise of a test episode
    INITIALIZATION = 4  # initial eta ~ N(0, I) of a job
    ENVIRONMENT_SETUP = 5  # anything an environment draws outside a rollout


class Sampling(enum.IntEnum):
    IID = 0  # z_n ~ N(0, I) independently (the paper)
    SYMMETRIC = 1  # antithetic pairs: z_{2m+1} = -z_{2m}

    @staticmethod
    def parse(text: str) -> "Sampling":
        """The protocol's spelling ("iid" or "symmetric"; "" means iid)."""
        if text in ("", "iid"):
            return Sampling.IID
        if text == "symmetric":
            return Sampling.SYMMETRIC
        raise ValueError(f"sampling: unknown {text!r}; accepted: iid, symmetric")


def philox4x32(counter: tuple[int, int, int, int], key: tuple[int, int]) -> tuple[int, int, int, int]:
    """One Philox4x32-10 block: 4 x 32-bit outputs of a 128-bit counter, 64-bit key."""
    c0, c1, c2, c3 = counter
    k0, k1 = key
    for _ in range(10):
        p0 = _PHILOX_M0 * c0
        p1 = _PHILOX_M1 * c2
        hi0, lo0 = p0 >> 32, p0 & _M32
        hi1, lo1 = p1 >> 32, p1 & _M32
        c0, c1, c2, c3 = hi1 ^ c1 ^ k0, lo1, hi0 ^ c3 ^ k1, lo0
        k0 = (k0 + _PHILOX_W0) & _M32
        k1 = (k1 + _PHILOX_W1) & _M32
    return c0, c1, c2, c3


# ln 2 split as in fdlibm (common/portable_math.cc).
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_SQRT_HALF = 0.70710678118654752440
_HALF_PI = 1.57079632679489661923
# The polynomial coefficients, each one correctly rounded division as the C++
# constant expressions are.
_LOG_C = [2.0 / 21.0, 2.0 / 19.0, 2.0 / 17.0, 2.0 / 15.0, 2.0 / 13.0, 2.0 / 11.0,
          2.0 / 9.0, 2.0 / 7.0, 2.0 / 5.0, 2.0 / 3.0]
_LOG_C0 = 2.0 / 23.0
_SIN_C0 = -1.0 / 355687428096000.0  # -1/17!
_SIN_C = [(+1, 1307674368000.0), (-1, 6227020800.0), (+1, 39916800.0), (-1, 362880.0),
          (+1, 5040.0), (-1, 120.0), (+1, 6.0)]
_COS_C0 = 1.0 / 20922789888000.0  # 1/16!
_COS_C = [(-1, 87178291200.0), (+1, 479001600.0), (-1, 3628800.0), (+1, 40320.0),
          (-1, 720.0), (+1, 24.0), (-1, 2.0)]
# In C++ "sp * x2 - 1.0 / 362880.0" is sp * x2 - (1.0 / 362880.0): the term is
# rounded once, then subtracted. Keep the magnitudes and apply + or -.
_SIN_T = [(s, 1.0 / v) for s, v in _SIN_C]
_COS_T = [(s, 1.0 / v) for s, v in _COS_C]


def portable_log(x: float) -> float:
    """Natural log of a positive, finite, normal x (PortableLog)."""
    m, e = math.frexp(x)  # m in [1/2, 1), exact
    if m < _SQRT_HALF:
        m = m * 2.0
        e = e - 1
    f = m - 1.0
    s = f / (2.0 + f)
    z = s * s
    r = _LOG_C0
    for c in _LOG_C:
        r = r * z + c
    r = r * z
    hfsq = 0.5 * f * f
    de = float(e)
    return de * _LN2_HI - ((hfsq - (s * (hfsq + r) + de * _LN2_LO)) - f)


def portable_cos_sin_two_pi(u: float) -> tuple[float, float]:
    """(cos(2 pi u), sin(2 pi u)) for u in [0, 1) (PortableCosSinTwoPi)."""
    t = u * 4.0
    q = math.floor(t)
    r = t - q
    if r > 0.5:
        r = r - 1.0
        q = q + 1
    x = r * _HALF_PI
    x2 = x * x
    sp = _SIN_C0
    for sign, c in _SIN_T:
        sp = sp * x2 + c if sign > 0 else sp * x2 - c
    sin_x = x - x * (x2 * sp)
    cp = _COS_C0
    for sign, c in _COS_T:
        cp = cp * x2 + c if sign > 0 else cp * x2 - c
    cos_x = 1.0 + x2 * cp
    quadrant = int(q) & 3
    if quadrant == 0:
        return cos_x, sin_x
    if quadrant == 1:
        return -sin_x, cos_x
    if quadrant == 2:
        return -cos_x, -sin_x
    return sin_x, -cos_x


_ONE_BELOW = float.fromhex("0x1.fffffffffffffp-1")
_TWO_M53 = float.fromhex("0x1.0p-53")


class RandomStream:
    """The stream of cell (seed, iteration, index, stream), as common/random.h.

    Draws walk a 32-bit block counter. Not thread safe (a small value type).
    """

    __slots__ = ("_stream", "_key", "_counter", "_block", "_next_word", "_cached")

    def __init__(self, seed: int, iteration: int, index: int, stream: int | StreamId) -> None:
        seed &= _M64
        iteration &= _M64
        index &= _M64
        stream = int(stream)
        self._stream = StreamId(stream) if stream in StreamId._value2member_map_ else stream
        self._key = (seed & _M32, seed >> 32)
        # Counter words: [block, index, iteration, stream | high bits].
        high = (((index >> 32) ^ (iteration >> 32)) << 8) & _M32
        self._counter = [0, index & _M32, iteration & _M32, (stream | high) & _M32]
        self._block: tuple[int, int, int, int] = (0, 0, 0, 0)
        self._next_word = 4
        self._cached: Optional[float] = None

    @property
    def stream(self) -> int | StreamId:
        return self._stream

    def _refill(self) -> None:
        self._block = philox4x32(tuple(self._counter), self._key)  # type: ignore[arg-type]
        self._counter[0] = (self._counter[0] + 1) & _M32
        self._next_word = 0

    def next_u64(self) -> int:
        if self._next_word > 2:
            self._refill()
        lo = self._block[self._next_word]
        hi = self._block[self._next_word + 1]
        self._next_word += 2
        return (hi << 32) | lo

    def uniform(self) -> float:
        """Uniform on (0, 1): never exactly 0 or 1."""
        u = (float(self.next_u64() >> 11) + 0.5) * _TWO_M53
        return u if u < 1.0 else _ONE_BELOW

    def normal(self) -> float:
        """Standard normal: Box-Muller, the sine half cached for the next call."""
        if self._cached is not None:
            value = self._cached
            self._cached = None
            return value
        radius = math.sqrt(-2.0 * portable_log(self.uniform()))
        cos_angle, sin_angle = portable_cos_sin_two_pi(self.uniform())
        self._cached = radius * sin_angle
        return radius * cos_angle

    def copy(self) -> "RandomStream":
        """An independent copy at the same position (what rpgpe._core.RandomStream.copy is)."""
        other = RandomStream.__new__(RandomStream)
        for slot in RandomStream.__slots__:
            value = getattr(self, slot)
            setattr(other, slot, list(value) if isinstance(value, list) else value)
        return other

    # Aliases in the C++ spelling, for readers of both.
    NextU64 = next_u64
    Uniform = uniform
    Normal = normal


def sample_noise(seed: int, iteration: int, index: int, sampling: Sampling | int,
                 stream: StreamId | int, d: int) -> np.ndarray:
    """z (length d) of sample ``index`` (SampleNoise); the scalar reference."""
    mirrored = int(sampling) == Sampling.SYMMETRIC and index % 2 == 1
    cell = index // 2 if int(sampling) == Sampling.SYMMETRIC else index
    rng = RandomStream(seed, iteration, cell, stream)
    z = np.array([rng.normal() for _ in range(d)], dtype=np.float64)
    if mirrored:
        z = -z
    return z


def sample_theta(eta: np.ndarray, tau: np.ndarray, seed: int, iteration: int, index: int,
                 sampling: Sampling | int, stream: StreamId | int) -> np.ndarray:
    """theta = eta + tau .* z for the same cell (SampleTheta)."""
    z = noise_block(seed, iteration, [index], sampling, stream, len(eta))[0]
    return np.asarray(eta, dtype=np.float64) + np.asarray(tau, dtype=np.float64) * z


# ---------------------------------------------------------------- numpy versions


def _philox_np(c0: np.ndarray, c1: np.ndarray, c2: np.ndarray, c3: np.ndarray,
               k0: np.ndarray, k1: np.ndarray) -> tuple[np.ndarray, ...]:
    """Philox4x32-10 on arrays of uint64 holding 32-bit words (elementwise)."""
    m32 = np.uint64(_M32)
    s32 = np.uint64(32)
    for _ in range(10):
        p0 = np.uint64(_PHILOX_M0) * c0
        p1 = np.uint64(_PHILOX_M1) * c2
        c0, c1, c2, c3 = (p1 >> s32) ^ c1 ^ k0, p1 & m32, (p0 >> s32) ^ c3 ^ k1, p0 & m32
        k0 = (k0 + np.uint64(_PHILOX_W0)) & m32
        k1 = (k1 + np.uint64(_PHILOX_W1)) & m32
    return c0, c1, c2, c3


def _uniform_np(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    bits = ((hi << np.uint64(32)) | lo) >> np.uint64(11)
    u = (bits.astype(np.float64) + 0.5) * _TWO_M53  # exact conversion: < 2^53
    return np.where(u < 1.0, u, _ONE_BELOW)


def _portable_log_np(x: np.ndarray) -> np.ndarray:
    m, e = np.frexp(x)
    small = m < _SQRT_HALF
    m = np.where(small, m * 2.0, m)
    e = np.where(small, e - 1, e)
    f = m - 1.0
    s = f / (2.0 + f)
    z = s * s
    r = np.full_like(x, _LOG_C0)
    for c in _LOG_C:
        r = r * z + c
    r = r * z
    hfsq = 0.5 * f * f
    de = e.astype(np.float64)
    return de * _LN2_HI - ((hfsq - (s * (hfsq + r) + de * _LN2_LO)) - f)


def _portable_cos_sin_two_pi_np(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = u * 4.0
    q = np.floor(t)
    r = t - q
    up = r > 0.5
    r = np.where(up, r - 1.0, r)
    q = np.where(up, q + 1.0, q)
    x = r * _HALF_PI
    x2 = x * x
    sp = np.full_like(u, _SIN_C0)
    for sign, c in _SIN_T:
        sp = sp * x2 + c if sign > 0 else sp * x2 - c
    sin_x = x - x * (x2 * sp)
    cp = np.full_like(u, _COS_C0)
    for sign, c in _COS_T:
        cp = cp * x2 + c if sign > 0 else cp * x2 - c
    cos_x = 1.0 + x2 * cp
    quadrant = q.astype(np.int64) & 3
    cos_out = np.select([quadrant == 0, quadrant == 1, quadrant == 2], [cos_x, -sin_x, -cos_x], sin_x)
    sin_out = np.select([quadrant == 0, quadrant == 1, quadrant == 2], [sin_x, cos_x, -sin_x], -cos_x)
    return cos_out, sin_out


def normals(seed: int, iteration: int, cells: np.ndarray | list[int], stream: StreamId | int,
            d: int) -> np.ndarray:
    """len(cells) x d: the first d normals of stream (seed, iteration, cell, stream).

    Row r equals ``[RandomStream(seed, iteration, cells[r], stream).normal() for
    _ in range(d)]`` bit for bit (normal 2b is the cosine half of block b,
    2b + 1 its sine half).
    """
    cells_u = np.asarray(cells, dtype=np.uint64).reshape(-1)
    rows = cells_u.shape[0]
    blocks = (d + 1) // 2
    seed &= _M64
    iteration &= _M64
    m32 = np.uint64(_M32)
    b = np.arange(blocks, dtype=np.uint64)[None, :] + np.zeros((rows, 1), dtype=np.uint64)
    c1 = (cells_u & m32)[:, None] + np.zeros((1, blocks), dtype=np.uint64)
    c2 = np.full((rows, blocks), iteration & _M32, dtype=np.uint64)
    high = ((cells_u >> np.uint64(32)) ^ np.uint64(iteration >> 32)) << np.uint64(8)
    c3 = ((np.uint64(int(stream)) | high) & m32)[:, None] + np.zeros((1, blocks), dtype=np.uint64)
    k0 = np.full((rows, blocks), seed & _M32, dtype=np.uint64)
    k1 = np.full((rows, blocks), seed >> 32, dtype=np.uint64)
    w0, w1, w2, w3 = _philox_np(b, c1, c2, c3, k0, k1)
    radius = np.sqrt(-2.0 * _portable_log_np(_uniform_np(w0, w1)))
    cos_a, sin_a = _portable_cos_sin_two_pi_np(_uniform_np(w2, w3))
    out = np.empty((rows, 2 * blocks), dtype=np.float64)
    out[:, 0::2] = radius * cos_a
    out[:, 1::2] = radius * sin_a
    return out[:, :d]


def noise_block(seed: int, iteration: int, indices: np.ndarray | list[int] | range,
                sampling: Sampling | int, stream: StreamId | int, d: int) -> np.ndarray:
    """len(indices) x d: row r is SampleNoise(seed, iteration, indices[r], ...).

    E.g. ``noise_block(seed, k, range(N), Sampling.IID, StreamId.PARAMETER_NOISE,
    d)`` is the N x d noise of iteration k.
    """
    idx = np.asarray(list(indices) if isinstance(indices, range) else indices,
                     dtype=np.int64).reshape(-1)
    if np.any(idx < 0):
        raise ValueError("indices: must be >= 0")
    if int(sampling) == Sampling.SYMMETRIC:
        z = normals(seed, iteration, idx // 2, stream, d)
        odd = (idx % 2 == 1)
        z[odd] = -z[odd]
        return z
    return normals(seed, iteration, idx, stream, d)
