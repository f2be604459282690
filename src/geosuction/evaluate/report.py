"""An experiment's files: the table as CSV and text, the per-record CSV, everything as JSON, the plot.

:func:`write_outputs` writes, atomically (through :mod:`geosuction.io`),
``<stem>.csv`` (the table's rows), ``<stem>_records.csv`` (one row per trial /
attempt / carton), ``<stem>.json`` (meta, rows and records), ``<stem>.txt``
(the printed table) and ``<stem>.png`` (:func:`.plots.plot_result`), with the
stem from :func:`result_stem`.
"""

from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["csv_bytes", "flatten", "json_ready", "result_stem", "write_outputs"]


def flatten(d: dict, prefix: str = "") -> dict:
    """One level of ``key_subkey`` columns; a rate dict becomes ``_k, _n, _rate, _ci_low, _ci_high``.

    Lists (per-frame points and the like) are left out: they stay in the JSON.
    """
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            if set(v) >= {"k", "n", "rate", "ci95"}:
                out[f"{key}_k"], out[f"{key}_n"], out[f"{key}_rate"] = v["k"], v["n"], v["rate"]
                out[f"{key}_ci_low"], out[f"{key}_ci_high"] = v["ci95"] or [None, None]
            else:
                out.update(flatten(v, f"{key}_"))
        elif not isinstance(v, (list, tuple)):
            out[key] = v
    return out


def csv_bytes(rows: list[dict]) -> bytes:
    """UTF-8 CSV of :func:`flatten` ed rows (the union of their columns, in first-seen order)."""
    flat = [flatten(r) for r in rows]
    fields: list[str] = []
    for r in flat:
        fields += [k for k in r if k not in fields]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    writer.writerows(flat)
    return buf.getvalue().encode()


def json_ready(obj: Any) -> Any:
    """Replace NaN/inf by None and numpy scalars by Python ones, recursively."""
    if isinstance(obj, dict):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def result_stem(result) -> str:
    """``<name>[_field][_<presets>]_<detection>``: ``grasp_gt``, ``grasp_field_both_gt``, ``clutter_offline``.

    The suite appears when it is not the paper's, the presets when they are
    not the single ``"default"`` (``both`` for paper and default).
    """
    m = result.meta
    parts = [result.name]
    if m.get("suite", "paper") != "paper":
        parts.append(m["suite"])
    presets = m.get("presets", ["default"])
    if presets != ["default"]:
        parts.append("both" if sorted(presets) == ["default", "paper"] else "+".join(presets))
    parts.append(m["detection"])
    return "_".join(parts)


def write_outputs(result, out: str | os.PathLike, table: str | None = None) -> list[Path]:
    """Write the experiment's five files into ``out`` (created); returns their paths."""
    from ..io import write_bytes, write_json
    from .experiments import format_table
    from .plots import plot_result

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    stem = result_stem(result)
    table = format_table(result) if table is None else table
    return [
        write_bytes(out / f"{stem}.csv", csv_bytes(result.rows)),
        write_bytes(out / f"{stem}_records.csv", csv_bytes(result.records)),
        write_json(out / f"{stem}.json", json_ready(result.to_dict())),
        write_bytes(out / f"{stem}.txt", (table + "\n").encode()),
        plot_result(result, out / f"{stem}.png"),
    ]
