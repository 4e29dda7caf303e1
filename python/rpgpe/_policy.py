"""rpgpe's deterministic policies a = pi(s; theta), bit for bit as the C++ worker.

The independent reference (tests/python/test_numerics.py): the worker and rpgpe.train
evaluate policies with the C++ code itself (rpgpe._core.Policy); this port, written apart, is
what the tests check it against. PolicySpec is used everywhere.

A port of common/policy.{h,cc}: "linear" (a = W phi(s)) and "mlp" (tanh hidden
layers, linear or output_tanh_scale * tanh output) on "identity" or "rbf"
features, with an optional constant bias feature appended last. theta layouts
are those of policy.h (W row-major; each MLP layer's W then its b).

Exactness. The C++ build (-O2, x86-64 without -march flags: SSE2, packets of 2
doubles, no FMA) evaluates with Eigen 3.4:
  * ``W * x`` (W a row-major view, x a vector; ``dst.setZero()`` then
    ``dst += 1 * product``):
      - W with one row: ``dst(0) = 0 + W.row(0).dot(x)``, and the dot product
        is Eigen's vectorised redux: products p_j = W_j x_j, two packet
        accumulators r0 = (p0, p1), r1 = (p2, p3) advanced by 4, then
        r0 + r1, one more packet when a pair remains, r0[0] + r0[1], then the
        last odd p_j; n < 2 is p0 alone (``_dot``);
      - W with several rows (general_matrix_vector_product<RowMajor>): per row
        c = (0, 0) advanced over pairs of columns, c[0] + c[1], then the last
        odd column, then 0 + that (``_row_dot``);
  * tanh and exp of doubles are scalar ``std::tanh``/``std::exp`` (Eigen 3.4
    has no double packet tanh on SSE; the RBF kernel calls std::exp), i.e.
    glibc, which ``math.tanh``/``math.exp`` call too;
  * an RBF kernel's squared norm is a strided row, so a sequential sum.
Every other operation is elementwise. Python's floats round each + - * /
correctly and never fuse, so following the same order gives the same bits.
This holds for every shape (tests/python/test_numerics.py checks linear,
rbf and mlp against rpgpe-dump-numerics).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Optional, Sequence

import numpy as np

__all__ = ["PolicySpec", "Policy", "make_policy", "parameter_dimension", "feature_map",
           "MAX_PARAMETERS", "MAX_HIDDEN_LAYERS", "MAX_HIDDEN_WIDTH"]

MAX_PARAMETERS = 10_000_000
MAX_HIDDEN_LAYERS = 16
MAX_HIDDEN_WIDTH = 65536


@dataclass
class PolicySpec:
    """The job's policy (proto rpgpe.v1.PolicySpec); "" / None mean the env's default."""

    kind: str = "linear"
    features: str = ""
    bias: Optional[bool] = None
    rbf_centers: list[list[float]] = field(default_factory=list)
    rbf_width: float = 1.0
    hidden: list[int] = field(default_factory=list)
    output_tanh_scale: float = 0.0
    rbf_widths: list[float] = field(default_factory=list)
    rbf_grid: int = 0

    @staticmethod
    def from_proto(p: object) -> "PolicySpec":
        return PolicySpec(
            kind=p.kind or "linear",  # type: ignore[attr-defined]
            features=p.features,  # type: ignore[attr-defined]
            bias=p.bias if p.HasField("bias") else None,  # type: ignore[attr-defined]
            rbf_centers=[list(c.values) for c in p.rbf_centers],  # type: ignore[attr-defined]
            rbf_width=p.rbf_width if p.HasField("rbf_width") else 1.0,  # type: ignore[attr-defined]
            hidden=list(p.hidden),  # type: ignore[attr-defined]
            output_tanh_scale=(p.output_tanh_scale  # type: ignore[attr-defined]
                               if p.HasField("output_tanh_scale") else 0.0),  # type: ignore[attr-defined]
            rbf_widths=list(p.rbf_widths),  # type: ignore[attr-defined]
            rbf_grid=p.rbf_grid if p.HasField("rbf_grid") else 0,  # type: ignore[attr-defined]
        )

    def to_proto(self, pb2: Any) -> Any:
        """The rpgpe.v1.PolicySpec (``pb2`` is the generated module), every field explicit."""
        p = pb2.PolicySpec(kind=self.kind, features=self.features, rbf_width=float(self.rbf_width),
                           hidden=[int(h) for h in self.hidden],
                           output_tanh_scale=float(self.output_tanh_scale),
                           rbf_widths=[float(w) for w in self.rbf_widths])
        if self.bias is not None:
            p.bias = bool(self.bias)
        if self.rbf_grid:
            p.rbf_grid = int(self.rbf_grid)
        for grid in self.rbf_centers:
            p.rbf_centers.add(values=[float(c) for c in grid])
        return p


# ---------------------------------------------------------------- Eigen's sums


def _dot(a: Sequence[float], b: Sequence[float]) -> float:
    """Eigen 3.4's a.dot(b) for dynamic contiguous double vectors on SSE2."""
    n = len(a)
    if n < 2:
        return a[0] * b[0]
    aligned2 = (n // 4) * 4
    aligned = (n // 2) * 2
    r00 = a[0] * b[0]
    r01 = a[1] * b[1]
    if aligned > 2:
        r10 = a[2] * b[2]
        r11 = a[3] * b[3]
        for j in range(4, aligned2, 4):
            r00 = r00 + a[j] * b[j]
            r01 = r01 + a[j + 1] * b[j + 1]
            r10 = r10 + a[j + 2] * b[j + 2]
            r11 = r11 + a[j + 3] * b[j + 3]
        r00 = r00 + r10
        r01 = r01 + r11
        if aligned > aligned2:
            r00 = r00 + a[aligned2] * b[aligned2]
            r01 = r01 + a[aligned2 + 1] * b[aligned2 + 1]
    res = r00 + r01
    for j in range(aligned, n):
        res = res + a[j] * b[j]
    return res


def _row_dot(a: Sequence[float], b: Sequence[float]) -> float:
    """One row of Eigen 3.4's row-major gemv kernel (before ``res += alpha * cc``)."""
    n = len(a)
    c0 = 0.0
    c1 = 0.0
    pairs = (n // 2) * 2
    for j in range(0, pairs, 2):
        c0 = a[j] * b[j] + c0
        c1 = a[j + 1] * b[j + 1] + c1
    cc = c0 + c1
    for j in range(pairs, n):
        cc = cc + a[j] * b[j]
    return cc


def _gemv(w: np.ndarray, x: Sequence[float]) -> list[float]:
    """dst.noalias() = w * x for a row-major w (rows x cols), as Eigen computes it."""
    rows, cols = w.shape
    if rows == 1:
        return [0.0 + _dot(w[0].tolist(), list(x))]
    if rows * cols <= 512:
        xs = list(x)
        return [0.0 + _row_dot(row, xs) for row in w.tolist()]
    # The same per-row sums, vectorised across rows (elementwise numpy ops are
    # correctly rounded float64 operations, so the bits are the same).
    xv = np.asarray(x, dtype=np.float64)
    c0 = np.zeros(rows)
    c1 = np.zeros(rows)
    pairs = (cols // 2) * 2
    for j in range(0, pairs, 2):
        c0 = w[:, j] * xv[j] + c0
        c1 = w[:, j + 1] * xv[j + 1] + c1
    cc = c0 + c1
    for j in range(pairs, cols):
        cc = cc + w[:, j] * xv[j]
    return (0.0 + cc).tolist()


# ---------------------------------------------------------------- features


class _Features:
    input_dim: int
    output_dim: int

    def map(self, state: Sequence[float]) -> list[float]:
        raise NotImplementedError

    def apply(self, w: np.ndarray, state: Sequence[float]) -> list[float]:
        """w * phi(state) in the C++ LinearFeatureMap::Apply order."""
        raise NotImplementedError


class _IdentityFeatures(_Features):
    def __init__(self, input_dim: int, bias: bool) -> None:
        self.input_dim = input_dim
        self.bias = bias
        self.output_dim = input_dim + (1 if bias else 0)

    def map(self, state: Sequence[float]) -> list[float]:
        out = [float(s) for s in state]
        if self.bias:
            out.append(1.0)
        return out

    def apply(self, w: np.ndarray, state: Sequence[float]) -> list[float]:
        action = _gemv(w[:, : self.input_dim], [float(s) for s in state])
        if self.bias:
            action = [a + b for a, b in zip(action, w[:, self.input_dim].tolist())]
        return action


class _RbfFeatures(_Features):
    def __init__(self, centres: list[list[float]], width: float, bias: bool) -> None:
        self.centres = centres  # K x input_dim
        self.inv_two_width_sq = 1.0 / (2.0 * width * width)
        self.bias = bias
        self.input_dim = len(centres[0])
        self.output_dim = len(centres) + (1 if bias else 0)

    def _kernel(self, k: int, state: Sequence[float]) -> float:
        c = self.centres[k]
        diff = c[0] - state[0]
        sq = diff * diff
        for i in range(1, len(c)):
            diff = c[i] - state[i]
            sq = sq + diff * diff
        return math.exp(-sq * self.inv_two_width_sq)

    def map(self, state: Sequence[float]) -> list[float]:
        s = [float(v) for v in state]
        out = [self._kernel(k, s) for k in range(len(self.centres))]
        if self.bias:
            out.append(1.0)
        return out

    def apply(self, w: np.ndarray, state: Sequence[float]) -> list[float]:
        s = [float(v) for v in state]
        cols = w.T.tolist()  # cols[k] = w.col(k)
        action = [0.0] * w.shape[0]
        for k in range(len(self.centres)):
            kk = self._kernel(k, s)
            action = [a + kk * c for a, c in zip(action, cols[k])]
        if self.bias:
            action = [a + b for a, b in zip(action, cols[len(self.centres)])]
        return action


def _centre_grid(grids: list[list[float]], state_dim: int) -> list[list[float]]:
    if len(grids) != state_dim:
        raise ValueError(f"policy.rbf_centers: need one list of centres per state dimension "
                         f"({state_dim}), got {len(grids)}")
    kernels = 1
    for i, g in enumerate(grids):
        if not g:
            raise ValueError(f"policy.rbf_centers[{i}]: must not be empty")
        for j, c in enumerate(g):
            if not math.isfinite(c):
                raise ValueError(f"policy.rbf_centers[{i}][{j}]: must be a finite number, got {c}")
        kernels *= len(g)
        if kernels > MAX_PARAMETERS:
            raise ValueError(f"policy.rbf_centers: the grid must have at most {MAX_PARAMETERS} kernels")
    # First dimension slowest (an odometer, last dimension fastest).
    out: list[list[float]] = [[]]
    for g in grids:
        out = [row + [float(c)] for row in out for c in g]
    return out


def feature_map(spec: PolicySpec, state_dim: int, default_features: str, default_bias: bool,
                default_rbf_centers: list[list[float]]) -> _Features:
    """phi of the spec with the environment's defaults filled in (MakeFeatures)."""
    name = spec.features or default_features
    bias = default_bias if spec.bias is None else bool(spec.bias)
    if name == "identity":
        return _IdentityFeatures(state_dim, bias)
    if name == "rbf":
        if not math.isfinite(spec.rbf_width) or spec.rbf_width <= 0.0:
            raise ValueError(f"policy.rbf_width: must be finite and > 0, got {spec.rbf_width}")
        grid = _centre_grid(spec.rbf_centers or default_rbf_centers, state_dim)
        return _RbfFeatures(grid, spec.rbf_width, bias)
    raise ValueError(f"policy.features: unknown '{name}'; accepted: identity, rbf")


# ---------------------------------------------------------------- policies


class Policy:
    """a = pi(s; theta). ``act(theta, state)`` returns a list of action_dim floats."""

    def __init__(self, features: _Features, action_dim: int, widths: list[int],
                 output_tanh_scale: float) -> None:
        self.features = features
        self._action_dim = action_dim
        self.widths = widths  # empty: linear; else n_1..n_L, action_dim
        self.output_tanh_scale = output_tanh_scale
        if widths:
            d = 0
            n_in = features.output_dim
            for n_out in widths:
                d += n_in * n_out + n_out
                n_in = n_out
            self._num_params = d
        else:
            self._num_params = action_dim * features.output_dim

    @property
    def num_params(self) -> int:
        return self._num_params

    @property
    def state_dim(self) -> int:
        return self.features.input_dim

    @property
    def action_dim(self) -> int:
        return self._action_dim

    def act(self, theta: np.ndarray, state: Sequence[float]) -> list[float]:
        theta = np.asarray(theta, dtype=np.float64)
        if not self.widths:
            w = theta.reshape(self._action_dim, self.features.output_dim)
            return self.features.apply(w, state)
        x = self.features.map(state)
        n_in = self.features.output_dim
        p = 0
        for l, n_out in enumerate(self.widths):
            w = theta[p: p + n_out * n_in].reshape(n_out, n_in)
            b = theta[p + n_out * n_in: p + n_out * n_in + n_out].tolist()
            p += n_out * n_in + n_out
            z = _gemv(w, x)
            if l + 1 < len(self.widths):
                x = [math.tanh(zi + bi) for zi, bi in zip(z, b)]
                n_in = n_out
            else:
                action = [zi + bi for zi, bi in zip(z, b)]
                if self.output_tanh_scale > 0.0:
                    s = self.output_tanh_scale
                    action = [s * math.tanh(a) for a in action]
                return action
        raise AssertionError("unreachable: an MLP has an output layer")


def _validate_kind(spec: PolicySpec) -> None:
    if spec.kind == "linear":
        if spec.hidden:
            raise ValueError(f"policy.hidden: only for policy.kind 'mlp', got {len(spec.hidden)} "
                             "widths with kind 'linear'")
        if spec.output_tanh_scale != 0.0:
            raise ValueError(f"policy.output_tanh_scale: only for policy.kind 'mlp', got "
                             f"{spec.output_tanh_scale} with kind 'linear'")
        return
    if spec.kind == "mlp":
        if not spec.hidden or len(spec.hidden) > MAX_HIDDEN_LAYERS:
            raise ValueError(f"policy.hidden: policy.kind 'mlp' needs 1 to {MAX_HIDDEN_LAYERS} "
                             f"layer widths, got {len(spec.hidden)}")
        for l, h in enumerate(spec.hidden):
            if h < 1 or h > MAX_HIDDEN_WIDTH:
                raise ValueError(f"policy.hidden[{l}]: must be in [1, {MAX_HIDDEN_WIDTH}], got {h}")
        if not math.isfinite(spec.output_tanh_scale) or spec.output_tanh_scale < 0.0:
            raise ValueError("policy.output_tanh_scale: must be finite and >= 0 (0: linear "
                             f"output), got {spec.output_tanh_scale}")
        return
    raise ValueError(f"policy.kind: unknown '{spec.kind}'; accepted: linear, mlp")


def make_policy(spec: PolicySpec, state_dim: int, action_dim: int, default_features: str = "identity",
                default_bias: bool = False,
                default_rbf_centers: Optional[list[list[float]]] = None) -> Policy:
    """The policy of ``spec`` for an environment (MakePolicy). ValueError naming the field."""
    _validate_kind(spec)
    features = feature_map(spec, state_dim, default_features, default_bias,
                           default_rbf_centers or [])
    if spec.kind == "linear":
        if action_dim * features.output_dim > MAX_PARAMETERS:
            raise ValueError(f"policy: outputs x feature_dim must be at most {MAX_PARAMETERS}, "
                             f"got {action_dim} x {features.output_dim}")
        return Policy(features, action_dim, [], 0.0)
    widths = list(spec.hidden) + [action_dim]
    policy = Policy(features, action_dim, widths, spec.output_tanh_scale)
    if policy.num_params > MAX_PARAMETERS:
        raise ValueError(f"policy.hidden: the MLP must have at most {MAX_PARAMETERS} parameters, "
                         f"got {policy.num_params} (feature_dim {features.output_dim}, hidden "
                         f"{','.join(map(str, spec.hidden))}, outputs {action_dim})")
    return policy


def parameter_dimension(spec: PolicySpec, state_dim: int, action_dim: int, **defaults: object) -> int:
    return make_policy(spec, state_dim, action_dim, **defaults).num_params  # type: ignore[arg-type]
