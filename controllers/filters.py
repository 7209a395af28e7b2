"""Sample-by-sample linear filters for the control laws (direct form I).

    y_k = sum_{i>=0} b_i x_(k-i) - sum_{j>=1} a_j y_(k-j)      (a_0 = 1)

Direct form I keeps the past inputs and outputs themselves, so a filter is put at a
steady state exactly (inputs x0, outputs G(1)·x0) and a recorded state replays exactly.
Long numerators (the SDTC's S spans the dead time) use a numpy dot product over a
doubled ring buffer, which is contiguous at every position; short ones use Python floats,
which cost less than a numpy call at that size.
"""

from __future__ import annotations

import operator
from collections import deque

import numpy as np

Array = np.ndarray

# Below this many taps a Python sum over a deque costs less than np.dot with its ring
# bookkeeping.
_SHORT = 24


class Fir:
    """y_k = sum_i b_i x_(k-i)."""

    __slots__ = ("_b", "_bl", "_buf", "_hist", "_len", "_pos", "_short")

    def __init__(self, b: Array) -> None:
        b = np.asarray(b, dtype=float).ravel()
        if b.size == 0:
            b = np.zeros(1)
        self._len = b.size
        self._short = b.size <= _SHORT
        self._bl = b.tolist()
        # For the long form the ring holds x newest-last; reversing b once lets the dot
        # product read the window in storage order.
        self._b = b[::-1].copy()
        self._buf = np.zeros(2 * b.size)
        self._pos = 0
        self._hist: deque[float] = deque([0.0] * b.size, maxlen=b.size)

    def reset(self, x0: float) -> None:
        self._buf[:] = x0
        self._hist = deque([x0] * self._len, maxlen=self._len)
        self._pos = 0

    def push(self, x: float) -> float:
        if self._short:
            h = self._hist
            h.appendleft(x)
            return sum(map(operator.mul, self._bl, h))
        p = self._pos
        n = self._len
        buf = self._buf
        buf[p] = x
        buf[p + n] = x
        p += 1
        if p == n:
            p = 0
        self._pos = p
        # After the write the window buf[p : p + n] holds x_(k-n+1) .. x_k in order.
        return float(self._b @ buf[p : p + n])

    def history(self) -> list[float]:
        """Past inputs, newest first."""
        if self._short:
            return list(self._hist)
        n = self._len
        return self._buf[self._pos : self._pos + n][::-1].tolist()


class Iir:
    """Direct form I filter b(z^-1)/a(z^-1), a[0] normalised to 1."""

    __slots__ = ("_a", "_fir", "_fir_push", "_gain", "_out", "last")

    def __init__(self, b: Array, a: Array) -> None:
        a = np.asarray(a, dtype=float).ravel()
        b = np.asarray(b, dtype=float).ravel()
        if a.size == 0 or a[0] == 0.0:
            raise ValueError("a[0] must be non-zero")
        b = b / a[0]
        a = a / a[0]
        self._fir = Fir(b)
        self._fir_push = self._fir.push
        self._a = [-float(x) for x in a[1:]]
        self._out: deque[float] = deque([0.0] * len(self._a), maxlen=max(len(self._a), 1))
        sa = float(np.sum(a))
        self._gain = float(np.sum(b)) / sa if sa != 0.0 else float("nan")
        self.last = 0.0

    def inputs(self) -> list[float]:
        """The past inputs, newest first."""
        return self._fir.history()

    def reset(self, x0: float) -> None:
        """Steady state for a constant input x0 (needs a finite DC gain unless x0 = 0)."""
        y0 = 0.0 if x0 == 0.0 else self._gain * x0
        if not np.isfinite(y0):
            raise ValueError("no steady state for a non-zero input: the filter integrates")
        self._fir.reset(x0)
        self._out = deque([y0] * len(self._a), maxlen=max(len(self._a), 1))
        self.last = y0

    def push(self, x: float) -> float:
        y = self._fir_push(x)
        if self._a:
            out = self._out
            y += sum(map(operator.mul, self._a, out))
            out.appendleft(y)
        self.last = y
        return y
