"""The scans of an ``/act`` or ``/act/batch`` body read straight from its bytes into a float32 array.

A batch of 16 robots carries 2,880 numbers. Parsed by orjson, each becomes a Python float in a
list, and the lists are then copied into an array. That took more of the server's time than
anything else outside the policy step (docs/API.md, "Where a call's time goes"). ``lex`` is a
compiled loop (numba, as the acting kernels in ``crar_common.jit``) that walks the JSON text once:
  * every ``"scan": [n, n, ...]`` of exactly ``n_beams`` numbers is parsed into a row of ``out``;
  * the rest of the text is copied to ``skel``, each such array replaced by its row's index.
The caller parses the small skeleton with orjson and checks that robot j's ``scan`` is the
integer j: so every parsed row is the ``scan`` field of the robot it belongs to, and nothing
else in the body was touched. Strings are copied as they are, escapes included, so a ``"scan"``
inside a string value is never taken for a key.

Exact, or not at all. A number is converted only on Clinger's fast path: its decimal digits as
an integer w <= 2^53 and a power of ten 10^e with |e| <= 22, both exact in float64, so ``w *
10^e`` (or ``w / 10^-e``) is one correctly rounded IEEE operation: the float64 that orjson,
pydantic and ``float()`` give for the same text. Anything else - a number with more significant
digits (as ``repr`` of a float32 gives), a sign, a leading zero, ``true``, a scan of another
length, a body that is not well-formed where the loop looks - makes ``lex`` return a negative
code, and the caller parses the whole body as before (orjson, or pydantic for its 422). Written
by hand: no JSON library here fills a NumPy array without making a Python float per number.
"""

from __future__ import annotations

import numpy as np

from crar_common import jit

POW10 = np.array([10.0**k for k in range(23)])  # 1e0 .. 1e22: every one exact in float64
_MAX_W = 1 << 53  # the largest integer mantissa converted exactly (Clinger's fast path)


def _is_ws(c) -> bool:
    return c == 32 or c == 9 or c == 10 or c == 13


def _lex(buf, out, skel):
    """(skeleton length, rows) of the JSON text ``buf`` (bytes), or (negative code, 0) when a scan
    is not in the fast form (module doc). ``out``: float32[rows max, n_beams], each range
    written as ``min(x, 1e6)`` in float64, then rounded to float32 (what the slow path does with
    an array); ``skel``: uint8 of at least ``len(buf)``."""
    pow10 = POW10
    max_w = _MAX_W
    n = len(buf)
    nb = out.shape[1]
    i = 0
    o = 0
    rows = 0
    while i < n:
        c = buf[i]
        if c != 34:  # outside a string: copied
            skel[o] = c
            o += 1
            i += 1
            continue
        j = i + 1  # a string, copied to its closing quote (an escaped character skipped whole)
        while j < n:
            d = buf[j]
            if d == 92:
                j += 2
            elif d == 34:
                break
            else:
                j += 1
        if j >= n:
            return -1, 0
        is_scan = j - i == 5 and buf[i + 1] == 115 and buf[i + 2] == 99 and buf[i + 3] == 97 and buf[i + 4] == 110
        for q in range(i, j + 1):
            skel[o] = buf[q]
            o += 1
        i = j + 1
        if not is_scan:
            continue
        k = i  # "scan", then a colon and an opening bracket: a key whose value is an array
        while k < n and _is_ws(buf[k]):
            k += 1
        if k >= n or buf[k] != 58:
            continue
        k += 1
        while k < n and _is_ws(buf[k]):
            k += 1
        if k >= n or buf[k] != 91:
            continue
        if rows >= out.shape[0]:
            return -2, 0
        for q in range(i, k):  # the colon and the white space, as they are
            skel[o] = buf[q]
            o += 1
        k += 1
        cnt = 0
        while True:  # number (, number)* ]
            while k < n and _is_ws(buf[k]):
                k += 1
            if k >= n:
                return -3, 0
            d = buf[k]
            if d < 48 or d > 57:  # a sign, true / false / null, a string, a nested array, "]"
                return -4, 0
            w = 0  # JSON's int part: 0 | [1-9][0-9]*
            nd = 0  # significant digits in w
            if d == 48:
                k += 1
            else:
                while k < n and 48 <= buf[k] <= 57:
                    w = w * 10 + (buf[k] - 48)
                    nd += 1
                    k += 1
                    if nd > 17:
                        return -5, 0
            e = 0
            if k < n and buf[k] == 46:  # the fraction: at least one digit
                k += 1
                if k >= n or buf[k] < 48 or buf[k] > 57:
                    return -4, 0
                while k < n and 48 <= buf[k] <= 57:
                    w = w * 10 + (buf[k] - 48)
                    e -= 1
                    k += 1
                    if w != 0:
                        nd += 1
                        if nd > 17:
                            return -5, 0
            if k < n and (buf[k] == 101 or buf[k] == 69):  # the exponent: e / E, a sign, digits
                k += 1
                sign = 1
                if k < n and (buf[k] == 43 or buf[k] == 45):
                    if buf[k] == 45:
                        sign = -1
                    k += 1
                if k >= n or buf[k] < 48 or buf[k] > 57:
                    return -4, 0
                x = 0
                while k < n and 48 <= buf[k] <= 57:
                    x = x * 10 + (buf[k] - 48)
                    k += 1
                    if x > 100000:
                        return -5, 0
                e += sign * x
            if w == 0:
                val = 0.0
            elif w > max_w or e < -22 or e > 22:
                return -5, 0  # not exact in one operation: parsed by the slow path
            elif e < 0:
                val = w / pow10[-e]  # eq.: one IEEE division of two exact doubles
            else:
                val = w * pow10[e]
            if cnt >= nb:
                return -6, 0
            out[rows, cnt] = min(val, 1e6)  # the clip of _step_input, then float32
            cnt += 1
            while k < n and _is_ws(buf[k]):
                k += 1
            if k >= n:
                return -3, 0
            if buf[k] == 44:
                k += 1
            elif buf[k] == 93:
                k += 1
                break
            else:
                return -4, 0
        if cnt != nb:
            return -6, 0
        r = rows  # the placeholder: the row's index, in decimal
        digits = 1
        t = r
        while t >= 10:
            t //= 10
            digits += 1
        for q in range(digits):
            skel[o + digits - 1 - q] = 48 + r % 10
            r //= 10
        o += digits
        rows += 1
        i = k
    return o, rows


_kernel = jit.kernel(_lex, helpers=("_is_ws",), module=globals()) if jit.ENABLED else None
ENABLED = _kernel is not None


def lex(body: bytes, n_beams: int) -> tuple[bytes, np.ndarray] | None:
    """(the skeleton text, float32[rows, n_beams] scans, clipped at 1e6) of a JSON body, or None when some scan is
    not in the fast form or the kernels are off (``CRAR_JIT=0``, no numba)."""
    k = _kernel
    if k is None:
        return None
    fn = k.compiled or k  # once compiled, numba's dispatcher directly (a call layer less: ~1 us)
    out = np.empty((len(body) // (2 * n_beams + 1) + 1, n_beams), np.float32)  # a scan: >= 2 n_beams + 1 bytes
    skel = np.empty(len(body), np.uint8)
    o, rows = fn(body, out, skel)
    if o < 0:
        return None
    return skel[:o].tobytes(), out[:rows]


def warm_up() -> None:
    """Compile (or load from the disk cache) the kernel now, not on the first request."""
    lex(b'{"scan": [1]}', 1)
