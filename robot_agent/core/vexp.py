"""exp and the logistic sigmoid as compiled functions that vectorise: no library call.

The learners' hot loops (`qnet_kernel`'s lanes of 32 learners, the softmax draw of every Q
agent and of the batched Table IV runner) evaluate ~100 sigmoids and 9 exps per learner and
control step. A call of the C library's ``exp`` cannot be turned into SIMD instructions, so
every one of them ran alone; these are straight-line arithmetic the compiler vectorises
over learners. (numba vectorises library calls only with Intel's SVML installed, which would
change the numbers of every compiled exp in the process, whichever module it is in.)

Both are Cephes' exp: x = n ln 2 + r with n = round(x log2 e) (ln 2 in two parts, so r is
exact to ~1e-19), exp(r) = (Q(r^2) + r P(r^2)) / (Q(r^2) - r P(r^2)) on |r| <= ln 2 / 2,
then times 2^n, built in the exponent bits.

- `exp(x)`: within 2 ulp of the exact value for |x| <= 708 (`tests/agent/test_vexp.py`
  measures it against the C library over the whole range); exactly 1 at 0; 0 below -708
  and at -inf (the C library gives subnormals down to -745: a softmax weight below
  e^-708 ~ 3e-308 is 0 either way next to the best action's 1); inf above 708; NaN stays
  NaN.
- `sigmoid(z)` = 1 / (1 + exp(-z)) as d / (d + 2^n (Q + rP)), d = Q - rP: one division;
  within 3 ulp, saturating at 1 for z > 708 and at exp(-708) ~ 3e-308 for z < -708.
"""

from __future__ import annotations

import numba
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from swarm_common import jitcache

jitcache.install()  # its cached kernels go stale with every project file it imports

__all__ = ["exp", "sigmoid"]

_SHIFTER = 6755399441055744.0  # 1.5 * 2^52: x * log2(e) + this rounds to an integer n
_LOG2E = 1.4426950408889634
_LN2_HI = 6.93145751953125e-1
_LN2_LO = 1.42860682030941723212e-6
_P0, _P1, _P2 = 1.26177193074810590878e-4, 3.02994407707441961300e-2, 9.99999999999999999910e-1
_Q0, _Q1, _Q2 = 3.00198505138664455042e-6, 2.52448340349684104192e-3, 2.27265548208155028766e-1
_Q3 = 2.00000000000000000009e0
_CLAMP = 708.0  # |x| beyond which the argument is clamped (2^n stays a normal number)


@intrinsic
def _bits(typingctx, x):  # type: ignore[no-untyped-def]
    """The IEEE bits of a float64 as an int64 (a free register move, vectorisable)."""
    sig = types.int64(types.float64)

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        return builder.bitcast(args[0], ir.IntType(64))

    return sig, codegen


@intrinsic
def _from_bits(typingctx, x):  # type: ignore[no-untyped-def]
    """The float64 whose IEEE bits are the int64 x."""
    sig = types.float64(types.int64)

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        return builder.bitcast(args[0], ir.DoubleType())

    return sig, codegen


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _cephes(v: float) -> tuple[float, float, float]:
    """(2^n, rP, Q) of v = n ln 2 + r, |v| <= 708: e^v = 2^n (Q + rP) / (Q - rP)."""
    t = v * _LOG2E + _SHIFTER
    n = t - _SHIFTER  # round(v log2 e)
    r = v - n * _LN2_HI
    r = r - n * _LN2_LO
    r2 = r * r
    p = r * ((_P0 * r2 + _P1) * r2 + _P2)
    q = ((_Q0 * r2 + _Q1) * r2 + _Q2) * r2 + _Q3
    # 2^n: n sits in t's low mantissa bits
    scale: float = _from_bits((_bits(t) + 1023) << 52)  # type: ignore[call-arg]
    return scale, p, q


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def sigmoid(z: float) -> float:
    """1 / (1 + exp(-z)), as d / (d + 2^n (Q + rP)) with d = Q - rP (see the module doc)."""
    x = -z
    x = x if x > -_CLAMP else -_CLAMP
    x = x if x < _CLAMP else _CLAMP
    scale, p, q = _cephes(x)
    d = q - p
    return d / (d + scale * (q + p))  # type: ignore[no-any-return]


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def exp(x: float) -> float:
    """e^x, as 2^n (Q + rP) / (Q - rP) (see the module doc): 0 below -708, inf above 708."""
    v = x if x > -_CLAMP else -_CLAMP
    v = v if v < _CLAMP else _CLAMP
    scale, p, q = _cephes(v)
    y = scale * ((q + p) / (q - p))
    y = 0.0 if x < -_CLAMP else y  # below the range, and -inf
    y = y if x <= _CLAMP else x * 1e308  # above the range: inf; NaN: NaN
    return y  # type: ignore[no-any-return]
