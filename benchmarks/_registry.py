"""Results shared between the benchmark modules and the end-of-run summary."""

from __future__ import annotations

#: name -> {"median_ms": float | None, ...extra}
RESULTS: dict[str, dict] = {}
#: free-form lines for the summary (skips, caveats)
NOTES: list[str] = []


def median_ms(benchmark) -> float | None:
    """The benchmark's median in ms, or None when benchmarks are disabled."""
    stats = getattr(benchmark, "stats", None)
    if stats is None or getattr(benchmark, "disabled", False):
        return None
    return float(stats.stats.median) * 1e3


def min_ms(benchmark) -> float | None:
    """The benchmark's fastest round in ms (what the code does when it has the CPU)."""
    stats = getattr(benchmark, "stats", None)
    if stats is None or getattr(benchmark, "disabled", False):
        return None
    return float(stats.stats.min) * 1e3


def record(name: str, benchmark=None, **extra) -> None:
    """Register a result for the summary (``extra`` also goes to the JSON's extra_info)."""
    entry = {"median_ms": median_ms(benchmark) if benchmark is not None else None,
             "min_ms": min_ms(benchmark) if benchmark is not None else None}
    entry.update(extra)
    RESULTS[name] = entry
    if benchmark is not None:
        for k, v in extra.items():
            benchmark.extra_info[k] = v
