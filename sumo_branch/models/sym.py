"""Math that works on floats and on CasADi symbols alike.

Every model function (policies, decision model, dynamics) is written once with these
helpers, so the simulator evaluates it on floats and the MPC builds it symbolically.
"""

from __future__ import annotations

import math

import casadi as ca

Scalar = float | ca.SX | ca.MX | ca.DM

_SYMBOLIC = (ca.SX, ca.MX, ca.DM)


def is_symbolic(*values: object) -> bool:
    """True if any value is a CasADi expression (SX, MX or DM)."""
    for value in values:  # noqa: SIM110 (a loop, not any(...): it runs in every rollout step)
        if isinstance(value, _SYMBOLIC):
            return True
    return False


# The float paths below come first: the pruning and the simulator call these on Python
# floats at every step, where the type dispatch was most of their time.


def fmax(a: Scalar, b: Scalar) -> Scalar:
    """Element-wise maximum."""
    if type(a) is float and type(b) is float:
        return max(a, b)
    return ca.fmax(a, b) if is_symbolic(a, b) else max(float(a), float(b))


def fmin(a: Scalar, b: Scalar) -> Scalar:
    """Element-wise minimum."""
    if type(a) is float and type(b) is float:
        return min(a, b)
    return ca.fmin(a, b) if is_symbolic(a, b) else min(float(a), float(b))


def clip(x: Scalar, lo: Scalar, hi: Scalar) -> Scalar:
    """Clamp ``x`` to ``[lo, hi]``."""
    return fmin(fmax(x, lo), hi)


def sqrt(x: Scalar) -> Scalar:
    """Square root."""
    return ca.sqrt(x) if is_symbolic(x) else math.sqrt(float(x))


def exp(x: Scalar) -> Scalar:
    """Exponential (float path guarded against overflow)."""
    if is_symbolic(x):
        return ca.exp(x)
    return math.exp(min(float(x), 700.0))


def sigmoid(x: Scalar) -> Scalar:
    """Logistic function ``1 / (1 + exp(-x))``, numerically safe on floats and symbols.

    On symbols it is written ``(1 + tanh(x / 2)) / 2`` (the same function), whose value
    and derivatives stay finite for any ``x``; ``exp`` overflows for far-away vehicles.
    """
    if is_symbolic(x):
        return 0.5 * (1.0 + ca.tanh(0.5 * x))
    xf = float(x)
    if xf >= 0.0:
        return 1.0 / (1.0 + math.exp(-xf))
    e = math.exp(xf)
    return e / (1.0 + e)


def if_else(cond: object, if_true: Scalar, if_false: Scalar) -> Scalar:
    """``if_true`` where ``cond`` holds, else ``if_false`` (CasADi ``if_else`` on symbols)."""
    if is_symbolic(cond, if_true, if_false):
        return ca.if_else(cond, if_true, if_false)
    return if_true if bool(cond) else if_false


def smooth_positive(x: Scalar, eps: Scalar) -> Scalar:
    """Smooth, strictly positive version of ``|x|``: ``sqrt(x^2 + eps^2)``."""
    return sqrt(x * x + eps * eps)
