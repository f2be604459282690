"""``read_frame`` of the reference 720p real frame (issue 11: under 5 ms).

Three ways a frame can be on disk and read: the shipped deflated ``.npz`` (what
``write_frame`` writes by default), the same arrays stored uncompressed
(``write_frame(compress=False)``), and that file memory-mapped
(``read_frame(mmap=True)``: no copy, no CRC); each with the colour and without
it (``read_frame(rgb=False)``, what ``geosuction score`` does when it draws no
overlay: scoring never reads the colour). Public API only; medians of rounds
after a warm-up.
"""

from __future__ import annotations

import pytest
from _registry import record
from _scenes import REALDATA_REASON, REFERENCE_FRAME, realdata_files

import geosuction as gs

TARGET_MS = 5.0

_REAL = [p for p in realdata_files() if p.name == REFERENCE_FRAME]


@pytest.fixture(scope="module")
def reference_paths(tmp_path_factory):
    if not _REAL:
        pytest.skip(REALDATA_REASON)
    shipped = _REAL[0]
    stored = tmp_path_factory.mktemp("io") / "stored.npz"
    gs.write_frame(stored, gs.read_frame(shipped), compress=False)
    return {"deflated": shipped, "stored": stored}


@pytest.mark.parametrize("rgb", [True, False], ids=["rgb", "no_rgb"])
@pytest.mark.parametrize("layout, mmap", [("deflated", False), ("stored", False),
                                          ("stored", True)],
                         ids=["deflated", "stored", "stored_mmap"])
def test_read_frame_720p(benchmark, reference_paths, layout, mmap, rgb):
    path = reference_paths[layout]
    frame = benchmark.pedantic(gs.read_frame, args=(path,), kwargs={"mmap": mmap, "rgb": rgb},
                               rounds=41, warmup_rounds=2, iterations=1)
    assert frame.shape == (720, 1280) and frame.n_objects == 12 and frame.has_rgb == rgb
    name = f"read_frame_720p_{layout}{'_mmap' if mmap else ''}{'' if rgb else '_no_rgb'}"
    record(name, benchmark, target_ms=TARGET_MS, file_mb=round(path.stat().st_size / 2**20, 1))
