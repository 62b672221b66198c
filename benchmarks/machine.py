"""What the machine was doing while a benchmark ran, for reading its timings.

This project's machine is a shared virtual one: on some days every timing is 1.2-2x
another day's, and while other guests are busy the hypervisor takes a third to a half of
its CPU time (the "steal" that ``top`` shows). A benchmark that prints the steal it ran
under lets two runs' timings be compared, or not.

>>> with CpuTime() as cpu:
...     _ = sum(range(10 ** 5))
>>> 0.0 <= cpu.steal_share <= 1.0
True
"""

from __future__ import annotations

from pathlib import Path

STAT = Path("/proc/stat")


def _cpu_ticks() -> list[int] | None:
    """The machine's summed CPU ticks (user, nice, system, idle, iowait, irq, softirq,
    steal, ...) from /proc/stat; None where there is none (not Linux)."""
    try:
        return [int(v) for v in STAT.read_text().splitlines()[0].split()[1:]]
    except (OSError, ValueError, IndexError):
        return None


class CpuTime:
    """Context manager: over its block, ``steal_share`` is the share of the time the
    machine wanted to run that the hypervisor gave to other guests (steal / (busy + steal);
    0 on a quiet host, NaN without /proc/stat) and ``busy_share`` the share of all CPU time
    spent busy (this process and any other)."""

    def __enter__(self):
        self._start = _cpu_ticks()
        self.steal_share = self.busy_share = float("nan")
        return self

    def __exit__(self, *exc):
        end = _cpu_ticks()
        if self._start is None or end is None:
            return False
        d = [b - a for a, b in zip(self._start, end)]
        idle = d[3] + (d[4] if len(d) > 4 else 0)
        steal = d[7] if len(d) > 7 else 0
        total = sum(d[:8])
        busy = total - idle - steal
        self.steal_share = steal / (busy + steal) if busy + steal > 0 else 0.0
        self.busy_share = busy / total if total > 0 else 0.0
        return False

    def to_dict(self) -> dict:
        return {"cpu_steal_share": round(self.steal_share, 3), "cpu_busy_share": round(self.busy_share, 3)}


def reference_ms(iterations: int = 200, repeats: int = 3) -> float:
    """Milliseconds for a fixed workload like the fitter's (per iteration: a small torch
    autograd graph over 2,000 points, forward and backward, and a few small numpy
    products), the fastest of ``repeats``. Timed beside a benchmark's figures it says how
    fast the machine ran then: on this shared machine the same code's timings move by a
    third within an hour at low steal, and a run's figures compare with another run's only
    in proportion to this."""
    import time

    import numpy as np
    import torch

    g = torch.Generator().manual_seed(0)
    points = torch.randn(2000, 3, generator=g, dtype=torch.float64)
    rows = torch.randn(3, 60, generator=g, dtype=torch.float64)
    grouped = np.random.default_rng(0).standard_normal((60, 2000))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(iterations):
            x = rows.clone().requires_grad_(True)
            moved = points + torch.from_numpy(x.detach().numpy() @ grouped).T * 1e-3 + x.sum()
            e = torch.sqrt(((moved[:, :2] - 0.5) ** 2).sum(-1) + 1e-6).mean() + (x ** 2).sum()
            e.backward()
            _ = x.grad.numpy() @ grouped
        best = min(best, 1000 * (time.perf_counter() - t0))
    return round(best, 1)
