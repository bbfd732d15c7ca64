"""Timing primitives and the machine a benchmark ran on (``sslnbv bench``): warm-up and the
median of repeated trials, FLOP counts, this machine's GEMM rate."""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable
from typing import Any

import numpy as np


def time_trials(fn: Callable[[], object], repeats: int, warmup: int = 1) -> list[float]:
    """Wall times of ``fn`` over ``repeats`` calls after ``warmup`` untimed ones."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times


def median_time(fn: Callable[[], object], repeats: int, warmup: int = 1) -> float:
    """Median wall time of ``fn`` over ``repeats`` calls after ``warmup`` untimed ones."""
    return float(np.median(time_trials(fn, repeats, warmup)))


def sync_device(device: Any) -> Callable[[], None]:
    """Waits for queued GPU work (a no-op on the CPU), so a timing covers the work."""
    import torch

    dev = torch.device(device)
    return (lambda: torch.cuda.synchronize(dev)) if dev.type == "cuda" else (lambda: None)


def count_flops(fn: Callable[[], object]) -> tuple[int, float]:
    """FLOPs of one call of ``fn`` (``torch.utils.flop_counter``) and its wall time.

    The counter sees the matrix products torch dispatches (linear layers, ``bmm``), not
    the elementwise work, so the achieved rate is a lower bound on the work done.
    """
    from torch.utils.flop_counter import FlopCounterMode

    t0 = time.perf_counter()
    with FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops()), time.perf_counter() - t0


# -- the machine -----------------------------------------------------------------------------
def machine() -> dict:
    """What ran the benchmark."""
    import torch

    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if "model name" in line)
    except (OSError, StopIteration):
        pass
    info: dict[str, Any] = {
        "cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
        "torch": torch.__version__, "torch_threads": torch.get_num_threads(),
        "platform": platform.platform()}
    try:
        info["load_avg_1min"] = round(os.getloadavg()[0], 2)  # other jobs share the cores
    except OSError:
        pass
    if torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(0)
    return info


def gemm_gflops(device: str = "cpu", n: int = 2048, repeats: int = 5,
                precision: str = "fp32") -> float:
    """This machine's matrix-multiply rate through torch, GFLOP/s, in float32 or
    bfloat16 (``precision``)."""
    import torch

    dtype = torch.bfloat16 if precision == "bf16" else torch.float32
    a = torch.randn(n, n, device=device, generator=torch.Generator(device).manual_seed(0))
    b = torch.randn(n, n, device=device, generator=torch.Generator(device).manual_seed(1))
    a, b = a.to(dtype), b.to(dtype)
    sync = sync_device(device)

    def run() -> None:
        a @ b
        sync()

    return 2 * n**3 / median_time(run, repeats) / 1e9
