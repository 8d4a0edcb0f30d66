"""Tiny timing helpers shared by the benchmark scripts."""

from __future__ import annotations

import time
from typing import Callable


def per_call(fn: Callable[[], object], min_time_s: float = 0.5, repeats: int = 5) -> float:
    """Best-of-`repeats` mean seconds per call, each repeat running >= min_time_s / repeats."""
    fn()
    n = 1
    while True:
        t = time.perf_counter()
        for _ in range(n):
            fn()
        dt = time.perf_counter() - t
        if dt > min_time_s / repeats:
            break
        n *= 2
    best = dt / n
    for _ in range(repeats - 1):
        t = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t) / n)
    return best


def fmt(seconds: float) -> str:
    if seconds < 1e-3:
        return f"{seconds * 1e6:.1f} us"
    if seconds < 1:
        return f"{seconds * 1e3:.2f} ms"
    return f"{seconds:.2f} s"
