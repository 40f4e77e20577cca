"""The machine a benchmark ran on, in one line: rates are comparable only on one CPU.

The bars were set on a Zen 5 host (LLVM's ``znver5``: AVX-512, 8 doubles per vector);
the same 2-core sandbox has also run on Zen 2 (``znver2``: AVX2, 4 doubles), where
the kernels run about 4 to 6 times slower and NumPy about 3 times slower. Every script
prints this line first, so that a figure says which machine it is from.
"""

from __future__ import annotations

import os

from llvmlite import binding as llvm


def describe() -> str:
    """``host CPU znver2 (AVX2, no AVX-512), 2 cpus, load average 0.84``."""
    try:
        features = llvm.get_host_cpu_features()
    except RuntimeError:  # LLVM cannot read them on every host: the name alone then
        features = {}
    simd = (
        "AVX-512"
        if features.get("avx512f")
        else "AVX2, no AVX-512"
        if features.get("avx2")
        else "no AVX2"
        if features
        else "vector width unknown"
    )
    return (
        f"host CPU {llvm.get_host_cpu_name()} ({simd}), {os.cpu_count()} cpus, "
        f"load average {os.getloadavg()[0]:.2f}"
    )
