"""Hostile inputs (issue 14): files, parameters, API calls, output paths, random frames.

Every case is one distinct hostile input; each must end in a ``ValueError`` /
``TypeError`` whose one-line message names the problem (pinned with
``match=``), or be accepted and scored within the invariants. Cases that still
fail are ``xfail(strict=True)`` with the fix they need and its owner. The
count of distinct inputs tried is printed in the terminal summary.
"""

from __future__ import annotations

import io
import json
import math
import re
import os
import struct
import tracemalloc
import warnings
import zipfile
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import geosuction as gs
from tools.analytic import Box, Plane, Sphere, render, rotation_matrix
from tools.fuzz import check_result
from geosuction.io import check_output_paths, read_frame, write_frame, write_json
from geosuction.params import params_from_mapping
from geosuction.pipeline import score_object

from .conftest import SUMMARY

TRIED: set[str] = set()


@pytest.fixture(autouse=True)
def _count(request):
    TRIED.add(request.node.nodeid)
    yield


@pytest.fixture(scope="module", autouse=True)
def _summary():
    yield
    n_hyp = sum(1 for t in TRIED if t.startswith("hyp:"))
    SUMMARY.append(f"hostile inputs: {len(TRIED)} distinct tried by tests/test_hostile.py "
                   f"({len(TRIED) - n_hyp} listed cases, {n_hyp} random frames)")


# ---------------------------------------------------------------- files

H, W = 24, 32


def _arrays(**over):
    a = {"rgb": np.zeros((H, W, 3), np.uint8), "depth": np.full((H, W), 0.8, np.float32),
         "K": np.array([[100.0, 0, W / 2], [0, 100.0, H / 2], [0, 0, 1]])}
    a.update(over)
    return {k: v for k, v in a.items() if v is not None}


def _npy(arr) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=True)
    return buf.getvalue()


def _header(shape, dtype, version=(1, 0)) -> bytes:
    buf = io.BytesIO()
    d = {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)), "fortran_order": False,
         "shape": tuple(shape)}
    (np.lib.format.write_array_header_1_0 if version == (1, 0)
     else np.lib.format.write_array_header_2_0)(buf, d)
    return buf.getvalue()


def _zip(path: Path, members: dict[str, bytes], method=zipfile.ZIP_DEFLATED) -> Path:
    with zipfile.ZipFile(path, "w", method) as z, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the duplicate-member case writes one name twice
        for name, data in members.items():
            z.writestr(name if "." in name else f"{name}.npy", data)
    return path


def _members(**over) -> dict[str, bytes]:
    return {k: _npy(v) for k, v in _arrays(**over).items()}


def _raw_zip(path: Path, entries: list[tuple[str, bytes, int, int]]) -> Path:
    """A zip whose sizes and CRCs are whatever we say: (name, deflated, crc, claimed size)."""
    out, central = bytearray(), bytearray()
    for name, raw, crc, usize in entries:
        off = len(out)
        nb = name.encode()
        out += struct.pack("<4s2B4HL2L2H", b"PK\x03\x04", 20, 0, 0, 8, 0, 0x21, crc, len(raw),
                           usize, len(nb), 0) + nb + raw
        central += struct.pack("<4s4B4HL2L5H2L", b"PK\x01\x02", 20, 0, 20, 0, 0, 8, 0, 0x21,
                               crc, len(raw), usize, len(nb), 0, 0, 0, 0, 0, off) + nb
    cd = len(out)
    out += central + struct.pack("<4s4H2LH", b"PK\x05\x06", 0, 0, len(entries), len(entries),
                                 len(central), cd, 0)
    path.write_bytes(bytes(out))
    return path


def _deflate(data: bytes) -> bytes:
    c = zlib.compressobj(6, zlib.DEFLATED, -15)
    return c.compress(data) + c.flush()


def _bomb_depth(tmp: Path, n: int, chunks: int = 1) -> Path:
    """A depth member declaring n x n float32 whose deflate stream is mostly zeros."""
    head = _header((n, n), np.float32)
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    zero = bytes(1 << 20)
    raw = c.compress(head) + b"".join(c.compress(zero) for _ in range(chunks)) + c.flush()
    members = _members(depth=None, rgb=None)
    entries = [(f"{k}.npy", _deflate(v), zlib.crc32(v), len(v)) for k, v in members.items()]
    rgb = _header((n, n, 3), np.uint8)  # header only: never reached
    entries.append(("rgb.npy", _deflate(rgb), zlib.crc32(rgb), len(rgb) + n * n * 3))
    entries.append(("depth.npy", raw, 0, len(head) + n * n * 4))
    return _raw_zip(tmp / "f.npz", entries)


def _text(p): p.write_text("frame_id,depth\n1,0.8\n"); return p             # noqa: E702
def _empty(p): p.write_bytes(b""); return p                                  # noqa: E702
def _binary(p): p.write_bytes(os.urandom(0) + bytes(range(256)) * 4); return p  # noqa: E702
def _npy_file(p): p.write_bytes(_npy(np.zeros((H, W)))); return p             # noqa: E702
def _json(p): p.write_text(json.dumps({"rgb": [], "depth": []})); return p    # noqa: E702


def _truncated(p):
    write_frame(p, gs.Frame(**{"rgb": _arrays()["rgb"], "depth_m": _arrays()["depth"],
                               "intrinsics": gs.Intrinsics(100, 100, 16, 12, W, H)}))
    data = p.read_bytes()
    p.write_bytes(data[: len(data) * 2 // 3])
    return p


def _flipped_stored(p):
    _zip(p, _members(), zipfile.ZIP_STORED)
    data = bytearray(p.read_bytes())
    i = data.index(b"depth.npy") + 200  # inside the depth payload
    data[i] ^= 0xFF
    p.write_bytes(bytes(data))
    return p


def _flipped_deflated(p):
    _zip(p, _members(rgb=np.arange(H * W * 3, dtype=np.uint8).reshape(H, W, 3)))
    data = bytearray(p.read_bytes())
    i = data.index(b"rgb.npy") + 60
    data[i] ^= 0x55
    p.write_bytes(bytes(data))
    return p


def _size_lie(p):
    members = _members(depth=None)
    entries = [(f"{k}.npy", _deflate(v), zlib.crc32(v), len(v)) for k, v in members.items()]
    # the header says 24x32 and the zip says so too, but the stream inflates to 64 MiB
    head = _header((H, W), np.float32)
    body = head + bytes(64 << 20)
    entries.append(("depth.npy", _deflate(body), zlib.crc32(body), len(head) + H * W * 4))
    return _raw_zip(p, entries)


def _members_file(**over):
    return lambda p: _zip(p, _members(**over))


def _raw_member(name, data):
    def make(p):
        m = _members()
        m[name.removesuffix(".npy")] = data
        return _zip(p, m)
    return make


FILE_CASES = [
    # (id, builder(path) -> path, match)
    ("text_file", _text, r"a text file, not an \.npz archive"),
    ("json_text", _json, r"a text file, not an \.npz archive"),
    ("empty_file", _empty, "empty file"),
    ("binary_junk", _binary, "not an .npz archive"),
    ("bare_npy", _npy_file, r"a single \.npy array"),
    ("truncated_zip", _truncated, r"f\.npz: "),
    ("crc_stored", _flipped_stored, "CRC mismatch|corrupt"),
    ("crc_deflated", _flipped_deflated, "corrupt|CRC"),
    ("size_lie_bomb", _size_lie, "more data than its header declares|corrupt"),
    ("header_200000sq", _raw_member("depth.npy", _header((200000, 200000), np.float32)),
     r"200000x200000 image \(40000\.0 MP\), above the 50 MP limit"),
    ("header_rgb_huge", _raw_member("rgb.npy", _header((100000, 100000, 3), np.uint8)),
     "above the 50 MP limit"),
    ("header_masks_bytes", _raw_member("masks.npy", _header((5000, H, W), np.float64)),
     "masks must be bool"),
    ("header_masks_many", _raw_member("masks.npy", _header((10**7, H, W), bool)),
     r"10000000 instance masks, above the 1000-mask limit"),
    ("header_K_huge", _raw_member("K.npy", _header((30000, 30000), np.float64)),
     r"K must have shape \(3, 3\)"),
    ("header_cam2base_huge", _raw_member("cam2base.npy", _header((10**5, 4, 4), np.float64)),
     r"cam2base must have shape \(4, 4\)"),
    ("header_labels_huge", _raw_member("labels.npy", _header((10**9,), "<U64")),
     "above the 2048 MiB limit|labels"),
    ("header_meta_huge", _raw_member("meta.npy", _header((10**6,), "<U8")), "meta must have"),
    ("header_garbage", _raw_member("depth.npy", b"\x93NUMPY\x01\x00\x10\x00{garbage}       \n"),
     "member 'depth' is not a valid .npy array"),
    ("header_not_npy", _raw_member("depth.npy", b"hello world"),
     "member 'depth' is not a valid .npy array"),
    ("header_v9", _raw_member("depth.npy", b"\x93NUMPY\x09\x00" + bytes(20)),
     "member 'depth' is not a valid .npy array"),
    ("header_only_depth", _raw_member("depth.npy", _header((H, W), np.float32)),
     "holds 0 bytes but its header declares 3072"),
    ("header_negative_shape", _raw_member("depth.npy", _header((H, -W), np.float32)),
     "negative shape|not a valid"),
    ("pickled_depth", _raw_member("depth.npy", _npy(np.array([[{"a": 1}]], dtype=object))),
     "Python objects .* pickle"),
    ("pickled_labels", _raw_member("labels.npy", _npy(np.array([1, "a"], dtype=object))),
     "Python objects .* pickle"),
    ("pickled_meta", _raw_member("meta.npy", _npy(np.array({"x": 1}, dtype=object))),
     "Python objects .* pickle"),
    ("missing_rgb", _members_file(rgb=None), "missing key 'rgb'"),
    ("missing_K", _members_file(K=None), "missing key 'K'"),
    ("missing_depth", _members_file(depth=None), r"missing key 'depth' \(or 'depth_raw'"),
    ("both_depths", _members_file(depth_raw=np.zeros((H, W), np.uint16)), "both 'depth'"),
    ("depth_raw_float", _members_file(depth=None, depth_raw=np.zeros((H, W)), depth_scale=0.001),
     "depth_raw must be uint16"),
    ("depth_raw_no_scale", _members_file(depth=None, depth_raw=np.ones((H, W), np.uint16)),
     "depth_raw needs 'depth_scale'"),
    ("depth_scale_negative", _members_file(depth=None, depth_raw=np.ones((H, W), np.uint16),
                                           depth_scale=np.float64(-0.001)),
     "depth_scale must be a positive number"),
    ("depth_scale_nan", _members_file(depth=None, depth_raw=np.ones((H, W), np.uint16),
                                      depth_scale=np.float64(np.nan)),
     "depth_scale must be a positive number"),
    ("depth_scale_vector", _members_file(depth=None, depth_raw=np.ones((H, W), np.uint16),
                                         depth_scale=np.ones(3)), "depth_scale must have a scalar"),
    ("depth_scale_string", _members_file(depth=None, depth_raw=np.ones((H, W), np.uint16),
                                         depth_scale=np.asarray("mm")), "depth_scale must be numeric"),
    ("depth_int", _members_file(depth=np.ones((H, W), np.int32)), "depth must be float metres"),
    ("depth_bool", _members_file(depth=np.ones((H, W), bool)), "depth must be float metres"),
    ("depth_complex", _members_file(depth=np.ones((H, W), complex)), "depth must be float metres"),
    ("depth_3d", _members_file(depth=np.ones((H, W, 1), np.float32)), r"depth must have shape \(H, W\)"),
    ("depth_1d", _members_file(depth=np.ones(H * W, np.float32)), r"depth must have shape \(H, W\)"),
    ("depth_scalar", _members_file(depth=np.float32(0.8)), r"depth must have shape \(H, W\)"),
    ("depth_empty", _members_file(depth=np.ones((0, 0), np.float32),
                                  rgb=np.zeros((0, 0, 3), np.uint8)), "depth is empty"),
    ("depth_all_nan", _members_file(depth=np.full((H, W), np.nan, np.float32)),
     "depth has no valid pixel: all 768 are NaN"),
    ("depth_all_zero", _members_file(depth=np.zeros((H, W), np.float32)),
     "depth has no valid pixel: all 768 are zero"),
    ("depth_all_negative", _members_file(depth=np.full((H, W), -0.8, np.float32)),
     "depth has no valid pixel: all 768 are negative"),
    ("depth_all_inf", _members_file(depth=np.full((H, W), np.inf, np.float32)),
     "depth has no valid pixel: all 768 are infinite"),
    ("depth_mixed_invalid", _members_file(depth=np.array([[np.nan, 0, -1, np.inf]] * H * 8,
                                                         np.float32).reshape(H, W)),
     r"depth has no valid pixel \(of 768: 192 NaN, 192 infinite, 192 zero, 192 negative\)"),
    ("depth_raw_all_zero", _members_file(depth=None, depth_raw=np.zeros((H, W), np.uint16),
                                         depth_scale=np.float64(0.001)),
     r"depth_raw\*depth_scale has no valid pixel: all 768 are zero"),
    ("depth_millimetres", _members_file(depth=np.full((H, W), 800.0, np.float32)),
     "looks like millimetres stored as metres"),
    ("rgb_2d", _members_file(rgb=np.zeros((H, W), np.uint8)), r"rgb must have shape \(H, W, 3\)"),
    ("rgb_rgba", _members_file(rgb=np.zeros((H, W, 4), np.uint8)), r"rgb must have shape \(H, W, 3\)"),
    ("rgb_float", _members_file(rgb=np.zeros((H, W, 3), np.float32)), "rgb must be uint8"),
    ("rgb_uint16", _members_file(rgb=np.zeros((H, W, 3), np.uint16)), "rgb must be uint8"),
    ("rgb_size", _members_file(rgb=np.zeros((H - 4, W, 3), np.uint8)), "rgb is 20x32 but depth is 24x32"),
    ("rgb_transposed", _members_file(rgb=np.zeros((W, H, 3), np.uint8)), "rgb is 32x24 but depth is 24x32"),
    ("K_2x2", _members_file(K=np.eye(2)), r"K must have shape \(3, 3\)"),
    ("K_flat", _members_file(K=np.ones(9)), r"K must have shape \(3, 3\)"),
    ("K_nan", _members_file(K=np.array([[np.nan, 0, 16], [0, 100, 12], [0, 0, 1]])), "K must be finite"),
    ("K_inf", _members_file(K=np.array([[np.inf, 0, 16], [0, 100, 12], [0, 0, 1]])), "K must be finite"),
    ("K_negative_f", _members_file(K=np.diag([-100.0, 100.0, 1.0])), "focal length must be positive"),
    ("K_zero_f", _members_file(K=np.array([[0.0, 0, 16], [0, 100, 12], [0, 0, 1]])),
     "focal length must be positive"),
    ("K_pp_outside", _members_file(K=np.array([[100.0, 0, 500], [0, 100, 12], [0, 0, 1]])),
     "principal point"),
    ("K_skew", _members_file(K=np.array([[100.0, 3, 16], [0, 100, 12], [0, 0, 1]])), "skew"),
    ("K_last_row", _members_file(K=np.array([[100.0, 0, 16], [0, 100, 12], [0, 0, 2]])),
     r"K must be \[\[fx, 0, cx\]"),
    ("K_string", _members_file(K=np.array([["a"] * 3] * 3)), "K must be numeric"),
    ("masks_2d", _members_file(masks=np.zeros((H, W), bool)), r"masks must have shape \(N, H, W\)"),
    ("masks_4d", _members_file(masks=np.zeros((1, 1, H, W), bool)), r"masks must have shape \(N, H, W\)"),
    ("masks_size", _members_file(masks=np.zeros((1, 10, 10), bool)),
     "masks have size 10x10 but the depth is 24x32"),
    ("masks_float", _members_file(masks=np.full((1, H, W), 0.5)), "masks must be bool"),
    ("masks_int_2", _members_file(masks=np.full((1, H, W), 2, np.uint8)), "masks must be bool"),
    ("masks_negative", _members_file(masks=np.full((1, H, W), -1, np.int8)), "masks must be bool"),
    ("masks_string", _members_file(masks=np.full((1, H, W), "x")), "masks must be bool"),
    ("labels_count", _members_file(masks=np.zeros((2, H, W), bool), labels=np.array(["x"])),
     "labels has 1 entries but there are 2 masks"),
    ("labels_ints", _members_file(masks=np.zeros((1, H, W), bool), labels=np.array([1])),
     "labels must be a 1-D array of str"),
    ("labels_2d", _members_file(masks=np.zeros((1, H, W), bool), labels=np.array([["a"]])),
     "labels must be a 1-D array of str"),
    ("labels_no_masks", _members_file(labels=np.array(["a"])), "labels given without masks"),
    ("cam2base_3x3", _members_file(cam2base=np.eye(3)), r"cam2base must have shape \(4, 4\)"),
    ("cam2base_mirror", _members_file(cam2base=np.diag([1.0, 1, -1, 1])), "not a proper rotation"),
    ("cam2base_scaled", _members_file(cam2base=np.diag([2.0, 2, 2, 1])), "not a proper rotation"),
    ("cam2base_nan", _members_file(cam2base=np.full((4, 4), np.nan)), "cam2base must be finite"),
    ("cam2base_last_row", _members_file(cam2base=np.ones((4, 4))), "last row"),
    ("timestamp_vector", _members_file(timestamp_s=np.ones(2)), "timestamp_s must have a scalar"),
    ("timestamp_nan", _members_file(timestamp_s=np.float64(np.nan)), "timestamp_s must be finite"),
    ("timestamp_string", _members_file(timestamp_s=np.asarray("noon")), "timestamp_s must be numeric"),
    ("meta_vector", _members_file(meta=np.array(["a", "b"])), "meta must have a scalar"),
    ("duplicate_member", lambda p: _zip(p, {**_members(), "depth.npy": _npy(np.ones((H, W), np.float32)),
                                            "depth": _npy(np.ones((H, W), np.float32))}),
     "member 'depth' appears twice"),
]


@pytest.mark.parametrize("build, match", [c[1:] for c in FILE_CASES], ids=[c[0] for c in FILE_CASES])
def test_hostile_file_is_one_line_valueerror(tmp_path, build, match):
    path = build(tmp_path / "f.npz")
    with pytest.raises(ValueError, match=match) as info:
        read_frame(path)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("f.npz"), msg
    assert "allow_pickle" not in msg


def test_directory_and_missing_path(tmp_path):
    with pytest.raises(ValueError, match="not a regular file"):
        read_frame(tmp_path)
    with pytest.raises(ValueError, match="no such frame file"):
        read_frame(tmp_path / "nope.npz")
    with pytest.raises(TypeError, match="path must be a str or os.PathLike"):
        read_frame(None)
    with pytest.raises(TypeError, match="max_pixels must be an int"):
        read_frame(tmp_path / "x.npz", max_pixels=1.5)
    with pytest.raises(ValueError, match="max_bytes must be positive"):
        read_frame(tmp_path / "x.npz", max_bytes=0)


def test_deflate_bomb_is_refused_before_inflating(tmp_path):
    """The issue's bomb: ~1 MB on disk, depth 16000^2 (1 GB inflated)."""
    path = _bomb_depth(tmp_path, 16000, chunks=64)
    tracemalloc.start()
    try:
        with pytest.raises(ValueError, match=r"16000x16000 image \(256\.0 MP\), above the 50 MP"):
            read_frame(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert path.stat().st_size < 2 << 20 and peak < 8 << 20


def test_byte_cap_refuses_before_inflating(tmp_path):
    path = _bomb_depth(tmp_path, 4000, chunks=2)  # 64 MB declared, within 50 MP
    tracemalloc.start()
    try:
        with pytest.raises(ValueError, match=r"above the 16 MiB limit \(read_frame\(max_bytes"):
            read_frame(path, max_bytes=16 << 20)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 8 << 20
    with pytest.raises(ValueError, match=r"above the 1 MP limit"):
        read_frame(path, max_pixels=1_000_000)


@pytest.mark.parametrize("variant", ["fortran", "big_endian", "float16", "float64", "stored",
                                     "masks_uint8", "extra_member", "depth_raw", "one_pixel"])
def test_odd_but_valid_files_load(tmp_path, variant):
    depth = np.full((H, W), 0.8, np.float32)
    a = _arrays()
    method = zipfile.ZIP_DEFLATED
    if variant == "fortran":
        a["depth"] = np.asfortranarray(depth)
        a["rgb"] = np.asfortranarray(a["rgb"])
    elif variant == "big_endian":
        a["depth"] = depth.astype(">f4")
    elif variant == "float16":
        a["depth"] = depth.astype(np.float16)
    elif variant == "float64":
        a["depth"] = depth.astype(np.float64)
    elif variant == "stored":
        method = zipfile.ZIP_STORED
    elif variant == "masks_uint8":
        a["masks"] = np.ones((2, H, W), np.uint8)
    elif variant == "extra_member":
        a["seg"] = np.zeros((H, W), np.int32)
    elif variant == "depth_raw":
        del a["depth"]
        a["depth_raw"] = np.full((H, W), 800, np.uint16)
        a["depth_scale"] = np.float32(0.001)
    elif variant == "one_pixel":
        a = {"rgb": np.zeros((1, 1, 3), np.uint8), "depth": np.full((1, 1), 0.8, np.float32),
             "K": np.array([[100.0, 0, 0], [0, 100.0, 0], [0, 0, 1]])}
    f = read_frame(_zip(tmp_path / "f.npz", {k: _npy(v) for k, v in a.items()}, method))
    assert f.depth_m.dtype == np.float32 and f.depth_m.flags.writeable
    np.testing.assert_allclose(f.depth_m, 0.8, rtol=1e-3)
    if variant == "extra_member":
        assert f.meta["ignored_keys"] == ["seg"]
    if variant == "masks_uint8":
        assert f.masks.dtype == bool and f.n_objects == 2


def test_mmap_read_is_a_private_copy(tmp_path):
    frame = gs.Frame(np.zeros((H, W, 3), np.uint8), np.full((H, W), 0.8, np.float32),
                     gs.Intrinsics(100, 100, 16, 12, W, H), masks=np.ones((1, H, W), bool))
    p = write_frame(tmp_path / "s.npz", frame, compress=False)
    f = read_frame(p, mmap=True)
    f.depth_m[0, 0] = 5.0  # copy-on-write: the file is untouched
    assert read_frame(p).depth_m[0, 0] == np.float32(0.8)
    np.testing.assert_array_equal(read_frame(p, mmap=True).masks, frame.masks)


# ---------------------------------------------------------------- parameters

PARAM_CASES = [
    (dict(cup_diameter_m=True), TypeError, "cup_diameter_m must be a number"),
    (dict(cup_diameter_m=None), TypeError, "cup_diameter_m must be a number"),
    (dict(cup_diameter_m="0.02"), TypeError, "cup_diameter_m must be a number"),
    (dict(cup_diameter_m=[0.02]), TypeError, "cup_diameter_m must be a number"),
    (dict(cup_diameter_m=math.nan), ValueError, "cup_diameter_m must be"),
    (dict(cup_diameter_m=math.inf), ValueError, "cup_diameter_m must be"),
    (dict(cup_diameter_m=-0.02), ValueError, "cup_diameter_m must be"),
    (dict(cup_diameter_m=0.0), ValueError, "cup_diameter_m must be"),
    (dict(cup_diameter_m=1e9), ValueError, "between 2 mm and 200 mm"),
    (dict(cup_diameter_m=1e308), ValueError, "between 2 mm and 200 mm"),
    (dict(cup_diameter_m=1e-7), ValueError, "between 2 mm and 200 mm"),
    (dict(cup_diameter_m=10.0), ValueError, "between 2 mm and 200 mm"),
    (dict(max_tilt_rad=-0.1), ValueError, "max_tilt_rad must be in"),
    (dict(max_tilt_rad=4.0), ValueError, "max_tilt_rad must be in"),
    (dict(max_tilt_rad=math.nan), ValueError, "max_tilt_rad must be finite"),
    (dict(max_tilt_rad="20deg"), TypeError, "max_tilt_rad must be a number"),
    (dict(window_scale=1e6), ValueError, r"window_scale must be in \[0.1, 10\]"),
    (dict(window_scale=0.0), ValueError, "window_scale"),
    (dict(window_scale=-1.0), ValueError, "window_scale"),
    (dict(s_min=2.0), ValueError, r"s_min must be in \[0, 1\]"),
    (dict(s_min=-0.5), ValueError, r"s_min must be in \[0, 1\]"),
    (dict(balance=1.5), ValueError, "balance must be in"),
    (dict(mask_margin_px=1e6), ValueError, "mask_margin_px must be in"),
    (dict(step_tol_m=5.0), ValueError, "step_tol_m must be in"),
    (dict(plane_tol_m=-1e-3), ValueError, "plane_tol_m"),
    (dict(n_candidates=0), ValueError, "n_candidates"),
    (dict(n_candidates=1.5), TypeError, "n_candidates"),
    (dict(n_candidates=True), TypeError, "n_candidates"),
    (dict(n_candidates=10**9), ValueError, "n_candidates must be <= 1000"),
    (dict(min_object_pixels=-5), ValueError, "min_object_pixels"),
    (dict(approach="sideways"), ValueError, "approach"),
    (dict(selection=None), ValueError, "selection"),
    (dict(noise="loud"), ValueError, "noise"),
    (dict(fill_holes="yes"), TypeError, "fill_holes"),
    (dict(method_params={"nope": 1}), ValueError, "unknown method 'nope'"),
    (dict(method_params={"knn": 1}), TypeError, r"method_params\['knn'\] must be a"),
    (dict(method_params=[1]), TypeError, "method_params must be a mapping"),
]


@pytest.mark.parametrize("kwargs, exc, match", PARAM_CASES,
                         ids=[f"{next(iter(k))}={next(iter(k.values()))!r}"[:40] for k, _, _ in PARAM_CASES])
def test_hostile_scoring_params(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        gs.ScoringParams(**kwargs)


MAPPING_CASES = [
    (None, TypeError, "scoring parameters must be a mapping"),
    ([("cup_diameter_mm", 20)], TypeError, "must be a mapping"),
    ("cup_diameter_mm=20", TypeError, "must be a mapping"),
    (42, TypeError, "must be a mapping"),
    ({"cup_diameter_mm": 1e308}, ValueError, "between 2 mm and 200 mm"),
    ({"cup_diameter_mm": 1e9}, ValueError, "between 2 mm and 200 mm"),
    ({"cup_diameter_mm": 0.0001}, ValueError, "between 2 mm and 200 mm"),
    ({"cup_diameter_mm": 10000}, ValueError, "between 2 mm and 200 mm"),
    # issue 22 defect 3: a wrong type is a ValueError naming the key, as a wrong value is
    ({"cup_diameter_mm": "abc"}, ValueError, "'cup_diameter_mm': must be a number, got 'abc'"),
    ({"cup_diameter_mm": True}, ValueError, "'cup_diameter_mm': must be a number"),
    ({"cup_diameter_mm": [1, 2]}, ValueError, "'cup_diameter_mm': must be a number"),
    ({"s_min": True}, ValueError, "'s_min': ScoringParams.s_min must be a number"),
    ({"knn_k": 1.5}, ValueError, "'knn_k': KnnParams.k must be an integer"),
    ({"knn": {"k": "x"}}, ValueError, "'knn.k': KnnParams.k must be an integer"),
    ({"approach": 3}, ValueError, "'approach': ScoringParams.approach must be one of"),
    ({"preset": 3}, ValueError, "preset must be one of"),
    ({"cup_diamter_mm": 20}, ValueError, "unknown scoring parameter 'cup_diamter_mm'"),
    ({"cup_diameter_mm": 20, "cup_diameter_m": 0.02}, ValueError, "given twice"),
    ({"max_tilt_deg": 1e6}, ValueError, "max_tilt_rad must be in"),
    ({"window_scale": 1e6}, ValueError, "window_scale"),
    ({"knn.bogus": 3}, ValueError, "unknown scoring parameter 'knn.bogus'"),
    ({"knn_bogus": 3}, ValueError, "unknown parameter 'knn_bogus' of method 'knn'"),
]


@pytest.mark.parametrize("values, exc, match", MAPPING_CASES, ids=[repr(v)[:40] for v, _, _ in MAPPING_CASES])
def test_hostile_params_from_mapping(values, exc, match):
    with pytest.raises(exc, match=match):
        params_from_mapping(values)


NUMPY_SCALARS = [dict(cup_diameter_m=np.float32(0.02)), dict(max_tilt_rad=np.float32(0.3)),
                 dict(n_candidates=np.int64(3)), dict(min_object_pixels=np.int32(20)),
                 dict(s_min=np.float16(0.5))]


def _scalar_id(k):
    return f"{next(iter(k))}={type(next(iter(k.values()))).__name__}"


@pytest.mark.parametrize("kwargs", NUMPY_SCALARS + [dict(cup_diameter_m=np.float64(0.03))],
                         ids=_scalar_id)
def test_numpy_scalars_are_accepted(kwargs):
    gs.ScoringParams(**kwargs)


@pytest.mark.parametrize("kwargs", NUMPY_SCALARS, ids=_scalar_id)
def test_numpy_scalar_params_give_strict_json(kwargs):
    json.dumps(gs.ScoringParams(**kwargs).to_dict(), allow_nan=False)


def test_numpy_scalars_in_a_mapping_and_intrinsics():
    p = params_from_mapping({"cup_diameter_mm": np.float32(20), "n_candidates": np.int64(4)})
    assert p.n_candidates == 4 and abs(p.cup_diameter_m - 0.02) < 1e-6
    k = gs.Intrinsics(np.float32(100), np.float64(100), np.float32(16), 12.0, np.int64(W), np.int32(H))
    assert (k.width, k.height) == (W, H)


# ---------------------------------------------------------------- API calls

K0 = gs.Intrinsics(100.0, 100.0, 15.5, 11.5, W, H)


def _frame(**over):
    kw = dict(rgb=np.zeros((H, W, 3), np.uint8), depth_m=np.full((H, W), 0.8, np.float32),
              intrinsics=K0, masks=np.ones((1, H, W), bool))
    kw.update(over)
    return gs.Frame(**kw)


API_CASES = [
    ("score_frame(None)", lambda: gs.score_frame(None), TypeError, "frame must be a geosuction.Frame"),
    ("score_frame(str)", lambda: gs.score_frame("f.npz"), TypeError, "got str"),
    ("score_frame(dict)", lambda: gs.score_frame({"rgb": 1}), TypeError, "got dict"),
    ("score_frame(list)", lambda: gs.score_frame([]), TypeError, "got list"),
    ("score_frame(ndarray)", lambda: gs.score_frame(np.zeros((H, W))), TypeError, "got ndarray"),
    ("score_frame(Path)", lambda: gs.score_frame(Path("f.npz")), TypeError, "Frame"),
    ("method=None", lambda: gs.score_frame(_frame(), method=None), ValueError, "method must be one of"),
    ("method=KNN", lambda: gs.score_frame(_frame(), method="KNN"), ValueError, "method must be one of"),
    ("method=''", lambda: gs.score_frame(_frame(), method=""), ValueError, "method must be one of"),
    ("method=3", lambda: gs.score_frame(_frame(), method=3), ValueError, "method must be one of"),
    ("params=str", lambda: gs.score_frame(_frame(), "paper"), TypeError, "params must be a ScoringParams"),
    ("params=dict", lambda: gs.score_frame(_frame(), {"cup_diameter_m": 0.02}), TypeError,
     "params must be a ScoringParams"),
    ("approach=zero", lambda: gs.score_frame(_frame(), approach=(0, 0, 0)), ValueError,
     "approach must be a finite non-zero"),
    ("approach=nan", lambda: gs.score_frame(_frame(), approach=(np.nan, 0, 1)), ValueError,
     "approach must be a finite"),
    ("approach=2-vector", lambda: gs.score_frame(_frame(), approach=(0, 1)), ValueError,
     "approach must be a 3-vector"),
    ("approach=str", lambda: gs.score_frame(_frame(), approach="down"), TypeError,
     "approach must be a 3-vector of numbers"),
    ("rng=-1", lambda: gs.score_frame(_frame(), rng=-1), ValueError, "rng must be None"),
    ("rng=1.5", lambda: gs.score_frame(_frame(), rng=1.5), ValueError, "rng must be None"),
    ("rng=str", lambda: gs.score_frame(_frame(), rng="seed"), ValueError, "rng must be None"),
    ("Frame(intrinsics=None)", lambda: _frame(intrinsics=None), TypeError,
     "intrinsics must be a geosuction.Intrinsics"),
    ("Frame(intrinsics=K array)", lambda: _frame(intrinsics=np.eye(3)), TypeError,
     "intrinsics must be a geosuction.Intrinsics"),
    ("Frame(depth=str)", lambda: _frame(depth_m="x"), TypeError, "depth_m must be an array"),
    ("Frame(depth=None)", lambda: _frame(depth_m=None), TypeError, "depth_m"),
    ("Frame(masks=str)", lambda: _frame(masks="x"), TypeError, "masks must be an array"),
    ("Frame(masks wrong size)", lambda: _frame(masks=np.ones((1, 5, 5), bool)), ValueError,
     "masks have size 5x5"),
    ("Frame(masks float)", lambda: _frame(masks=np.full((1, H, W), 0.5)), ValueError, "masks must be bool"),
    ("Frame(rgb float)", lambda: _frame(rgb=np.zeros((H, W, 3))), ValueError, "rgb must be uint8"),
    ("Frame(rgb size)", lambda: _frame(rgb=np.zeros((2, 2, 3), np.uint8)), ValueError, "rgb is 2x2"),
    ("Frame(timestamp str)", lambda: _frame(timestamp_s="noon"), TypeError, "timestamp_s must be a real"),
    ("Frame(timestamp inf)", lambda: _frame(timestamp_s=math.inf), ValueError, "timestamp_s must be finite"),
    ("Frame(labels=5)", lambda: _frame(labels=5), TypeError, "labels must be a sequence of str"),
    ("Frame(meta=None)", lambda: _frame(meta=None), TypeError, "meta must be a dict"),
    ("Frame(cam2base mirror)", lambda: _frame(cam2base=np.diag([1.0, 1, -1, 1])), ValueError,
     "not a proper rotation"),
    ("Intrinsics(width=2.5)", lambda: gs.Intrinsics(100, 100, 16, 12, 2.5, H), ValueError,
     "width must be a whole number"),
    ("Intrinsics(width=inf)", lambda: gs.Intrinsics(100, 100, 16, 12, math.inf, H), ValueError,
     "width must be a whole number"),
    ("Intrinsics(width=True)", lambda: gs.Intrinsics(100, 100, 16, 12, True, H), TypeError,
     "width must be an integer"),
    ("Intrinsics(width='640')", lambda: gs.Intrinsics(100, 100, 16, 12, "640", H), TypeError, "width"),
    ("Intrinsics(height=0)", lambda: gs.Intrinsics(100, 100, 16, 12, W, 0), ValueError, "size must be positive"),
    ("Intrinsics(width=-5)", lambda: gs.Intrinsics(100, 100, 16, 12, -5, H), ValueError, "must be positive"),
    ("Intrinsics(fx=None)", lambda: gs.Intrinsics(None, 100, 16, 12, W, H), TypeError, "fx must be a real"),
    ("Intrinsics(fx='100')", lambda: gs.Intrinsics("100", 100, 16, 12, W, H), TypeError, "fx must be a real"),
    ("Intrinsics(fx=nan)", lambda: gs.Intrinsics(math.nan, 100, 16, 12, W, H), ValueError, "fx must be finite"),
    ("Intrinsics(fy=-1)", lambda: gs.Intrinsics(100, -1, 16, 12, W, H), ValueError, "focal length must be positive"),
    ("Intrinsics(cx=inf)", lambda: gs.Intrinsics(100, 100, math.inf, 12, W, H), ValueError, "cx must be finite"),
    ("score_object(mask wrong size)", lambda: score_object(_frame(), np.ones((10, 10), bool),
                                                           np.array([0, 0, 1.0]), gs.ScoringParams(), "sobel"),
     ValueError, r"mask has shape \(10, 10\) but the frame is 24x32"),
    ("score_object(mask=None)", lambda: score_object(_frame(), None, np.array([0, 0, 1.0]),
                                                     gs.ScoringParams(), "sobel"), ValueError, "mask has shape"),
    ("score_object(method=bad)", lambda: score_object(_frame(), np.ones((H, W), bool), np.array([0, 0, 1.0]),
                                                      gs.ScoringParams(), "bad"), ValueError, "method must be one of"),
]


@pytest.mark.parametrize("call, exc, match", [c[1:] for c in API_CASES], ids=[c[0] for c in API_CASES])
def test_hostile_api_call(call, exc, match):
    with pytest.raises(exc, match=match):
        call()


# Fixed in the scorer (they were strict xfails naming the fix).
def test_score_object_params_none_is_typeerror():
    with pytest.raises(TypeError, match="params must be a ScoringParams"):
        score_object(_frame(), np.ones((H, W), bool), np.array([0, 0, 1.0]), None, "sobel")


def test_score_object_float_mask_is_refused():
    with pytest.raises(ValueError, match="must be bool"):
        score_object(_frame(), np.full((H, W), 0.5), np.array([0, 0, 1.0]), gs.ScoringParams(), "sobel")


def test_approach_towards_the_camera_is_refused():
    with pytest.raises(ValueError, match="approach"):
        gs.score_frame(_frame(), approach=(0, 0, -1), rng=0)


def test_huge_approach_is_normalised_or_refused_cleanly():
    res = gs.score_frame(_frame(), approach=(1e300, 1e300, 1e300), rng=0)
    np.testing.assert_allclose(res.approach, np.ones(3) / math.sqrt(3))


@pytest.mark.parametrize("method", ["sobel", "knn", "ransac"])
def test_huge_focal_length_is_bounded_work(method, memory_cap):
    depth, ids = render([Plane((0, 0, -1.0), 0.8), Box((0, 0, 0.75), (0.1, 0.1, 0.1))],
                        gs.Intrinsics(1e8, 1e8, 31.5, 23.5, 64, 48))
    frame = gs.Frame(np.zeros(depth.shape + (3,), np.uint8), depth,
                     gs.Intrinsics(1e8, 1e8, 31.5, 23.5, 64, 48), masks=(ids == 1)[None])
    res = gs.score_frame(frame, method=method, rng=0)
    assert not check_result(frame, res)


def test_float32_max_depth_pixels_are_ignored():
    d = np.full((H, W), 0.8, np.float32)
    d[3:6, 3:6] = np.finfo(np.float32).max
    res = gs.score_frame(_frame(depth_m=d), method="sobel", rng=0)
    assert not check_result(_frame(depth_m=d), res)


@pytest.fixture
def memory_cap():
    """Cap this process's address space at +1.5 GiB so a runaway allocation is a
    MemoryError, never the machine's OOM killer; restored after the test."""
    resource = pytest.importorskip("resource")
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    with open("/proc/self/statm") as fh:
        vm = int(fh.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
    cap = vm + (3 << 29)
    if hard != resource.RLIM_INFINITY:
        cap = min(cap, hard)
    resource.setrlimit(resource.RLIMIT_AS, (cap, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


# ---------------------------------------------------------------- output paths


def test_output_is_an_input(tmp_path):
    inp = tmp_path / "frame.npz"
    inp.write_bytes(b"x")
    with pytest.raises(ValueError, match=r"--out: .*frame\.npz is an input file; refusing"):
        check_output_paths({"--out": inp}, [inp])
    link = tmp_path / "link.json"
    link.symlink_to(inp)
    with pytest.raises(ValueError, match="is an input file"):
        check_output_paths({"--out": link}, [inp])
    hard = tmp_path / "hard.json"
    os.link(inp, hard)
    with pytest.raises(ValueError, match="is an input file"):
        check_output_paths({"--overlay": hard}, [inp])
    with pytest.raises(ValueError, match="is an input file"):
        check_output_paths({"--out": tmp_path / "sub" / ".." / "frame.npz"}, [str(inp)])


def test_two_outputs_one_path(tmp_path):
    with pytest.raises(ValueError, match="--overlay and --out are the same file"):
        check_output_paths({"--out": tmp_path / "a.png", "--overlay": tmp_path / "a.png"})
    with pytest.raises(ValueError, match="both write to standard output"):
        check_output_paths({"--out": "-", "--json-out": "-"})


def test_trailing_slash_is_a_directory(tmp_path):
    out = check_output_paths({"--out": f"{tmp_path}/sub/"}, default_names={"--out": "results.json"})
    assert out["--out"] == tmp_path / "sub" / "results.json" and (tmp_path / "sub").is_dir()
    with pytest.raises(ValueError, match="--out: .* is a directory; give a file name"):
        check_output_paths({"--out": f"{tmp_path}/other/"})
    with pytest.raises(ValueError, match="is a directory; give a file name"):
        check_output_paths({"--out": tmp_path})


def test_missing_parents_created_or_refused_before_work(tmp_path):
    out = check_output_paths({"--out": tmp_path / "a" / "b" / "r.json"})
    assert out["--out"].parent.is_dir()
    with pytest.raises(ValueError, match="output directory does not exist"):
        check_output_paths({"--out": tmp_path / "x" / "r.json"}, create_dirs=False)
    (tmp_path / "afile").write_text("")
    with pytest.raises(ValueError, match="--out: cannot create directory"):
        check_output_paths({"--out": tmp_path / "afile" / "r.json"})
    with pytest.raises(ValueError, match="not a regular file"):
        check_output_paths({"--out": "/dev/null"})
    with pytest.raises(ValueError, match="empty output path"):
        check_output_paths({"--out": ""})
    with pytest.raises(TypeError, match="outputs must be a mapping"):
        check_output_paths(["a.json"])
    assert check_output_paths({"--out": None, "--json": "-"}) == {"--json": Path("-")}


def test_atomic_writes_keep_normal_permissions(tmp_path):
    old = os.umask(0o027)
    try:
        new = write_json(tmp_path / "new.json", {"a": 1})
        assert (new.stat().st_mode & 0o777) == 0o640
        existing = tmp_path / "existing.json"
        existing.write_text("{}")
        os.chmod(existing, 0o604)
        write_json(existing, {"b": 2})
        assert (existing.stat().st_mode & 0o777) == 0o604
    finally:
        os.umask(old)
    with pytest.raises(ValueError):
        write_json(tmp_path / "bad.json", {"x": math.nan})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["existing.json", "new.json"]


# ---------------------------------------------------------------- random frames

CAM = st.builds(
    lambda h, w, f, ax, dx, dy: gs.Intrinsics(w * f, w * f * ax, (w - 1) / 2 + dx, (h - 1) / 2 + dy, w, h),
    st.integers(16, 80), st.integers(16, 100), st.floats(0.5, 3.0), st.sampled_from([1.0, 0.5, 2.0]),
    st.floats(-8, 8), st.floats(-8, 8),
)
CORRUPTIONS = ["nan", "inf", "zero", "negative", "stray", "quantise", "stripes", "all_nan",
               "float16", "far"]


def _corrupt(d, kinds, rng):
    d = d.copy()
    for kind in kinds:
        sel = rng.random(d.shape) < rng.uniform(0.01, 0.5)
        if kind == "nan":
            d[sel] = np.nan
        elif kind == "inf":
            d[sel] = np.inf
        elif kind == "zero":
            d[sel] = 0
        elif kind == "negative":
            d[sel] = -1
        elif kind == "stray":  # flying pixels in front, at least a cup radius from the camera
            few = rng.random(d.shape) < 0.01
            d[few] = rng.uniform(0.05, 0.3, int(few.sum()))
        elif kind == "quantise":
            d = np.round(d / 0.002) * 0.002
        elif kind == "stripes":
            d[:, ::5] = 0
        elif kind == "all_nan":
            d[:] = np.nan
        elif kind == "float16":
            d = d.astype(np.float16).astype(np.float32)
        elif kind == "far":
            d[sel] = rng.uniform(5, 15, int(sel.sum()))
    return d.astype(np.float32)


@st.composite
def random_frames(draw):
    K = draw(CAM)
    z0 = draw(st.floats(0.25, 2.5))
    tilt = draw(st.floats(0, 1.1))
    n = rotation_matrix((1, 0.3, 0), tilt) @ np.array([0, 0, -1.0])
    prims = [Plane(tuple(n), float(-n[2] * z0))]
    half = z0 * K.width / (2 * K.fx)
    for _ in range(draw(st.integers(0, 4))):
        size = z0 * draw(st.floats(0.05, 0.4))
        c = (draw(st.floats(-half, half)), draw(st.floats(-half, half)), z0 - size)
        if draw(st.booleans()):
            prims.append(Box(c, (size, size * 1.3, size),
                             rotation_matrix((0.2, 1, 0.1), draw(st.floats(0, 3.1)))))
        else:
            prims.append(Sphere(c, size / 2))
    depth, ids = render(prims, K)
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    depth = _corrupt(depth + rng.normal(0, 0.001, depth.shape).astype(np.float32) * (depth > 0),
                     draw(st.lists(st.sampled_from(CORRUPTIONS), max_size=3, unique=True)), rng)
    mask_kind = draw(st.sampled_from(["rendered", "rendered", "rendered", "none", "empty", "full",
                                      "pixel", "overlap", "noise"]))
    base = np.stack([ids == i for i in range(1, len(prims))]) if len(prims) > 1 else np.zeros((0,) + ids.shape, bool)
    masks = {"rendered": base, "none": None, "empty": np.zeros((2,) + ids.shape, bool),
             "full": np.ones((1,) + ids.shape, bool),
             "pixel": np.pad(np.ones((1, 1, 1), bool), ((0, 0), (0, ids.shape[0] - 1), (0, ids.shape[1] - 1))),
             "overlap": np.concatenate([base, base.any(axis=0, keepdims=True)]),
             "noise": rng.random((2,) + ids.shape) < 0.3}[mask_kind]
    params = draw(st.one_of(st.none(), st.builds(
        gs.ScoringParams, cup_diameter_m=st.floats(0.005, 0.08), max_tilt_rad=st.floats(0.1, 1.5),
        window_scale=st.floats(0.3, 3.0), s_min=st.floats(0, 1), n_candidates=st.integers(1, 8))))
    approach = draw(st.one_of(st.none(), st.just((0.0, 0.0, 1.0)),
                              st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(0.2, 1))))
    frame = gs.Frame(rng.integers(0, 255, depth.shape + (3,), dtype=np.uint8), depth, K, masks=masks)
    return frame, params, approach, seed


def _hypothesis_case(method):
    @settings(max_examples=25, deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                     HealthCheck.filter_too_much])
    @given(case=random_frames())
    def check(case):
        frame, params, approach, seed = case
        TRIED.add(f"hyp:{method}:{seed}:{frame.shape}:{frame.n_objects}")
        try:
            res = gs.score_frame(frame, params, method=method, approach=approach, rng=seed)
        except (ValueError, TypeError) as exc:
            assert "\n" not in str(exc)
            return
        problems = check_result(frame, res)
        assert not problems, problems
    return check


@pytest.mark.parametrize("method", sorted(gs.METHODS))
def test_random_frames_keep_every_invariant(method):
    _hypothesis_case(method)()


# ================================================================ issue 22: files, resume, datasets,
# Dask, secrets (defects 4-10, 12; the harness/IO/batch section; CLI cases live in their own section)

def _one_frame(tmp_path: Path, name: str = "a.npz") -> Path:
    from tools.analytic import make_frame

    K = gs.Intrinsics(200.0, 200.0, 79.5, 59.5, 160, 120)
    frame = make_frame([Plane((0, 0, -1.0), 0.6), Box((0, 0, 0.57), (0.10, 0.08, 0.06))], K,
                       noise_m=0.0005, rng=1)
    p = tmp_path / name
    write_frame(p, frame)
    return p


def _cli(*args):
    from click.testing import CliRunner

    from geosuction.cli import cli

    return CliRunner().invoke(cli, [str(a) for a in args])


def _scored_lines(path: Path) -> list[str]:
    return [line for line in path.read_text().splitlines() if line.strip()]


def test_resume_refuses_a_record_that_is_not_ours(tmp_path):
    """Defect 4: ``"n_grasps": "x"`` was a ValueError traceback; now exit 2, one line, file kept."""
    a = _one_frame(tmp_path)
    out = tmp_path / "r.jsonl"
    assert _cli("score", a, "--out", out, "--jobs", 1).exit_code == 0
    rec = json.loads(out.read_text())
    rec["n_grasps"] = "x"
    out.write_text(json.dumps(rec) + "\n")
    before = out.read_bytes()
    r = _cli("score", a, "--out", out, "--resume", "--jobs", 1)
    assert r.exit_code == 2, r.output
    (line,) = r.stderr.strip().splitlines()
    assert str(out) in line and "line 1" in line and "'n_grasps' is 'x'" in line
    assert out.read_bytes() == before


@pytest.mark.parametrize("content", [
    pytest.param(None, id="npz_renamed_jsonl"),
    pytest.param(b'{"rows": [1, 2]}\n{"rows": []}\n', id="foreign_json_lines"),
    pytest.param(b"frame,score\na,1\n", id="csv"),
    pytest.param(b"[1, 2, 3]\n", id="json_array"),
])
def test_resume_never_adopts_or_truncates_a_foreign_file(tmp_path, content):
    """Defect 4: a ``.npz`` renamed ``.jsonl`` was cut at its last newline and JSON appended."""
    a = _one_frame(tmp_path)
    out = tmp_path / "r.jsonl"
    out.write_bytes(a.read_bytes() if content is None else content)
    before = out.read_bytes()
    r = _cli("score", a, "--out", out, "--resume", "--jobs", 1)
    assert r.exit_code == 2, r.output
    (line,) = r.stderr.strip().splitlines()
    assert str(out) in line and "refusing to resume" in line
    assert out.read_bytes() == before


def test_resume_keeps_a_last_line_without_newline(tmp_path):
    """Defect 4: the last record, its newline lost, was dropped (and its frame scored again)."""
    a, b = _one_frame(tmp_path, "a.npz"), _one_frame(tmp_path, "b.npz")
    out = tmp_path / "r.jsonl"
    assert _cli("score", a, "--out", out, "--jobs", 1).exit_code == 0
    out.write_bytes(out.read_bytes().rstrip(b"\n"))
    kept = out.read_bytes()
    r = _cli("score", a, b, "--out", out, "--resume", "--jobs", 1, "--json")
    assert r.exit_code == 0, r.output
    assert [json.loads(x)["frame"] for x in r.stdout.splitlines()] == ["b"]  # a was not redone
    assert out.read_bytes().startswith(kept + b"\n")
    assert [json.loads(x)["frame"] for x in _scored_lines(out)] == ["a", "b"]


def test_resume_skips_a_torn_line_and_keeps_it(tmp_path):
    """A line cut by a kill stays in the file (never truncated); resume scores that frame again."""
    from geosuction.batch import read_results

    a = _one_frame(tmp_path)
    out = tmp_path / "r.jsonl"
    out.write_text('{"frame_id": "a.npz", "method": "sob')
    done, needs_newline = read_results(out)
    assert done == {} and needs_newline
    r = _cli("score", a, "--out", out, "--resume", "--jobs", 1)
    assert r.exit_code == 0, r.output
    lines = out.read_text().splitlines()
    assert lines[0] == '{"frame_id": "a.npz", "method": "sob' and json.loads(lines[1])["frame"] == "a"


def test_resume_refuses_a_fifo_without_blocking(tmp_path):
    from geosuction.batch import read_results

    fifo = tmp_path / "r.jsonl"
    os.mkfifo(fifo)
    with pytest.raises(ValueError, match=r"r\.jsonl: not a regular file"):
        read_results(fifo)


def test_a_file_name_that_is_not_utf8_scores(tmp_path):
    """Defect 6: ``bad\\xff\\xfe.npz`` was refused ("surrogates not allowed", batch.frame_seed)."""
    from geosuction.batch import frame_seed
    from geosuction.service import score_files

    src = _one_frame(tmp_path)
    name = os.fsdecode(b"bad\xff\xfe.npz")
    bad = tmp_path / name
    try:
        bad.write_bytes(src.read_bytes())
    except (UnicodeEncodeError, OSError):
        pytest.skip("this file system refuses names that are not UTF-8")
    (rep,) = list(score_files([bad], jobs=1, out=tmp_path / "r.jsonl"))
    assert rep.error is None and rep.records[0]["n_grasps"] == 1
    # the seed hashes the name's bytes; a UTF-8 name keeps the seed it always had
    assert frame_seed(0, name).spawn_key != frame_seed(0, "bad.npz").spawn_key
    assert frame_seed(0, "x/é.npz").spawn_key == (zlib.crc32("é.npz".encode()),)
    (line,) = _scored_lines(tmp_path / "r.jsonl")
    assert json.loads(line)["frame_id"] == str(bad)


# ---------------------------------------------------------------- decoded size and work (defect 5)

def _claimed(path: Path, h: int, w: int,
             masks: tuple[tuple[int, ...], object] | None = None) -> Path:
    """A small file whose headers claim an (h, w) frame: every member's stream holds only its
    .npy header (so it is refused before inflating, or reported truncated)."""
    entries = []
    k = _npy(np.array([[w, 0, w / 2], [0, w, h / 2], [0, 0, 1.0]]))
    entries.append(("K.npy", _deflate(k), zlib.crc32(k), len(k)))
    for name, shape, dtype in (("rgb", (h, w, 3), np.uint8), ("depth", (h, w), np.float32)) + (
            (("masks",) + masks,) if masks else ()):
        head = _header(shape, dtype)
        n = int(np.prod(shape)) * np.dtype(dtype).itemsize
        entries.append((f"{name}.npy", _deflate(head), zlib.crc32(head), len(head) + n))
    return _raw_zip(path, entries)


def _peak_read(path: Path, **kw) -> tuple[str, int]:
    tracemalloc.start()
    try:
        with pytest.raises(ValueError) as info:
            read_frame(path, **kw)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return str(info.value), peak


def test_masks_bomb_inside_the_old_limits_is_refused_before_inflating(tmp_path):
    """Defect 5: 1.85 MB of uint8 masks (155000 x 96 x 128) peaked at 3.7 GB in read_frame."""
    for dtype in (np.uint8, np.bool_):
        path = _claimed(tmp_path / "f.npz", 96, 128, ((155000, 96, 128), dtype))
        msg, peak = _peak_read(path)
        assert msg == ("f.npz: masks declare 155000 instance masks, above the 1000-mask limit "
                       "(each is an object to score; read_frame(max_masks=...))")
        assert peak < 8 << 20


def test_a_45_mp_frame_from_a_small_file_is_refused_before_inflating(tmp_path):
    """Defect 5: a 45 MP frame from a 415 KB file took 2.5 GB and over 60 s."""
    path = _claimed(tmp_path / "f.npz", 5000, 9000)
    msg, peak = _peak_read(path)
    assert path.stat().st_size < 2 << 20 and peak < 8 << 20
    assert msg.startswith("f.npz: scoring it needs about 6738 MiB (45.0 MP at 150 B per pixel, "
                          "300 MiB of decoded arrays, 0 masks) from a 0.00 MiB file")
    assert msg.endswith("(read_frame(max_expansion=...))")
    # the same grid is fine from a file large enough to hold a real frame of that size
    assert "truncated" in _peak_read(path, max_expansion=math.inf)[0]


def test_integer_masks_count_their_bool_copy(tmp_path):
    """uint8 masks are converted to bool: the work counts both copies."""
    shape = (300, 960, 1280)  # 352 MiB as uint8, and 352 more for the bool copy
    msg, _ = _peak_read(_claimed(tmp_path / "f.npz", 960, 1280, (shape, np.uint8)))
    px = 960 * 1280
    work = (150 * px + 7 * px + 2 * 300 * px) / 2**20  # K's 128 bytes do not show
    assert msg.startswith(f"f.npz: scoring it needs about {work:.0f} MiB (1.2 MP at 150 B per "
                          f"pixel, {(7 + 300) * px / 2**20:.0f} MiB of decoded arrays, 300 masks)"), msg
    as_bool, _ = _peak_read(_claimed(tmp_path / "g.npz", 960, 1280, (shape, np.bool_)))
    assert "truncated" in as_bool  # 536 MiB of work: under the floor, so read (and truncated)


def test_masks_covering_the_image_over_and_over_are_refused(tmp_path):
    """Defect 5: 10^4 masks on a 96 x 128 frame scored for over 60 s; 1000 full masks
    (inside the count limit) are 1000 images of work."""
    a = _arrays(masks=np.ones((1000, H, W), bool))
    path = _zip(tmp_path / "f.npz", {k: _npy(v) for k, v in a.items()})
    with pytest.raises(ValueError, match=r"^f\.npz: the 1000 masks' bounding boxes cover the "
                       r"24x32 image 1000\.0 times, above the 4x limit .*max_mask_cover"):
        read_frame(path)
    few = _zip(tmp_path / "g.npz", {k: _npy(v) for k, v in _arrays(
        masks=np.ones((4, H, W), bool)).items()})
    assert read_frame(few).n_objects == 4
    assert read_frame(path, max_mask_cover=1000).n_objects == 1000


def _score_peak(path: Path) -> tuple[int, str, int]:
    """``geosuction score path`` in a fresh interpreter: exit code, stderr, peak RSS (bytes).

    The peak is the interpreter's own high-water mark (``VmHWM``, reset by
    ``execve``): ``ru_maxrss`` keeps the forking parent's at the fork, which
    in a long test session is already above a gigabyte.
    """
    import subprocess
    import sys

    code = ("import resource, sys\n"
            "from geosuction.cli import cli\n"
            "try:\n"
            f"    cli(['score', {str(path)!r}], standalone_mode=False)\n"
            "    rc = 0\n"
            "except SystemExit as e:\n"
            "    rc = e.code\n"
            "try:\n"
            "    kb = next(int(line.split()[1]) for line in open('/proc/self/status')\n"
            "              if line.startswith('VmHWM:'))\n"
            "except OSError:  # not Linux\n"
            "    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
            "print(rc, kb)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=600)
    rc, kb = out.stdout.split()[-2:]
    return int(rc), out.stderr, int(kb) * 1024


@pytest.mark.parametrize("case", ["masks_uint8", "masks_bool", "45mp", "many_masks"])
def test_every_bomb_under_2mb_is_one_line_and_under_1gb(tmp_path, case):
    path = tmp_path / f"{case}.npz"
    if case == "many_masks":
        _zip(path, {k: _npy(v) for k, v in _arrays(masks=np.zeros((10**4, H, W), bool)).items()})
    else:
        _claimed(path, *((5000, 9000) if case == "45mp" else (96, 128)),
                 None if case == "45mp" else ((155000, 96, 128),
                                              np.uint8 if case == "masks_uint8" else np.bool_))
    assert path.stat().st_size < 2 << 20
    rc, err, peak = _score_peak(path)
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and f"{case}.npz" in lines[0], err
    assert peak < 1 << 30


@pytest.mark.slow
def test_the_largest_frame_a_2mb_file_may_hold_scores_under_1gb(tmp_path):
    """The worst accepted case: the work floor's whole 640 MiB as pixels (4.2 MP, no masks:
    offline segmentation), from a file padded to just under 2 MB."""
    from geosuction import io as gio

    h, w = 2000, 2120
    assert (gio.PEAK_BYTES_PER_PIXEL * h * w + 7 * h * w) < gio.WORK_FLOOR_BYTES
    rng = np.random.default_rng(0)
    depth = np.full((h, w), 0.8, np.float32)
    for k in range(12):
        r, c = rng.integers(0, h - h // 6), rng.integers(0, w - w // 6)
        depth[r:r + h // 8, c:c + w // 8] = 0.75 - 0.002 * k
    arrays = {"rgb": np.zeros((h, w, 3), np.uint8), "depth": depth,
              "K": np.array([[0.9 * w, 0, w / 2], [0, 0.9 * w, h / 2], [0, 0, 1.0]]),
              "pad": rng.integers(0, 255, 1_900_000, dtype=np.uint8)}
    path = tmp_path / "big.npz"
    np.savez_compressed(path, **arrays)
    assert path.stat().st_size < 2_000_000
    rc, err, peak = _score_peak(path)
    assert rc == 0, err
    assert peak < 1 << 30


# ---------------------------------------------------------------- write_frame types (defect 7)

def test_write_frame_misuse_raises_documented_types(tmp_path):
    """Defect 7: write_frame(p, None) was AttributeError, a directory IsADirectoryError."""
    frame = gs.Frame(np.zeros((H, W, 3), np.uint8), np.full((H, W), 0.8, np.float32),
                     gs.Intrinsics(100.0, 100.0, W / 2, H / 2, W, H))
    with pytest.raises(TypeError, match="frame must be a geosuction.Frame, got NoneType"):
        write_frame(tmp_path / "a.npz", None)
    with pytest.raises(TypeError, match="path must be a str or os.PathLike, got int"):
        write_frame(3, frame)
    with pytest.raises(TypeError, match="extra must be a mapping"):
        write_frame(tmp_path / "a.npz", frame, extra=[1, 2])
    with pytest.raises(ValueError, match=r"is a directory; give write_frame a file name"):
        write_frame(tmp_path, frame)
    with pytest.raises(ValueError, match=r"is a directory; give write_frame a file name"):
        write_frame(f"{tmp_path}/new/", frame)
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # nothing left behind
    assert read_frame(write_frame(tmp_path / "a.npz", frame)).shape == (H, W)


# ---------------------------------------------------------------- dataset URIs (defect 8)

@pytest.mark.parametrize("text, shown", [
    ("0-100000000", "'0-100000000'"),
    ("0-" + "9" * 5000, "'0-9999999999"),  # a number of 5000 digits, never converted
    ("100000000-100000001", "'100000000-100000001'"),
    ("189,190", "190"),
])
def test_id_ranges_are_checked_before_expansion(text, shown):
    """Defect 8: ``scenes=0-100000000`` reached 4.75 GB and 51 s before 'must be in 0-189'."""
    from geosuction.datasets import parse_ids

    tracemalloc.start()
    try:
        with pytest.raises(ValueError, match=r"^scenes must be in 0-189, got " + re.escape(shown)):
            parse_ids(text, "scenes", lo=0, hi=189)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 1 << 20


def test_a_long_repeated_selection_stays_small():
    from geosuction.datasets import parse_ids

    text = ",".join(["0-189"] * 20000)
    tracemalloc.start()
    try:
        assert parse_ids(text, "scenes", lo=0, hi=189) == tuple(range(190))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 4 << 20


def test_a_graspnet_uri_with_a_huge_range_is_one_line(tmp_path):
    from geosuction.datasets import open_source

    from .graspnet_layout import write_scene

    write_scene(tmp_path, 100, views=(0,))
    with pytest.raises(ValueError, match=r"^scenes must be in 0-189, got '0-100000000'$"):
        open_source(f"graspnet:{tmp_path}?scenes=0-100000000")
    r = _cli("score", f"graspnet:{tmp_path}?scenes=0-{10**12}")
    assert r.exit_code == 2 and len(r.stderr.strip().splitlines()) == 1, r.output
    assert "scenes must be in 0-189" in r.stderr


# ---------------------------------------------------------------- Dask (defects 9, 10)

def test_a_tls_scheduler_without_tls_configuration_is_one_line(tmp_path, monkeypatch):
    """Defect 9: ``--scheduler tls://127.0.0.1:18786`` was a TypeError traceback."""
    pytest.importorskip("distributed")
    from geosuction.batch import check_scheduler_address

    for var in [v for v in os.environ if v.startswith("DASK_DISTRIBUTED__COMM__TLS")]:
        monkeypatch.delenv(var)
    with pytest.raises(ValueError, match=r"^tls://127\.0\.0\.1:18786: a tls:// scheduler needs a "
                       r"TLS configuration .*none is set$"):
        check_scheduler_address("tls://127.0.0.1:18786")
    assert check_scheduler_address("127.0.0.1:8786") == "127.0.0.1:8786"  # tcp: Dask's to judge
    r = _cli("score", _one_frame(tmp_path), "--scheduler", "tls://127.0.0.1:18786")
    assert r.exit_code == 2 and "Traceback" not in r.output
    (line,) = r.stderr.strip().splitlines()
    assert "tls://127.0.0.1:18786" in line and "TLS configuration" in line


def test_a_tls_configuration_that_cannot_load_is_one_line():
    dask = pytest.importorskip("dask")
    pytest.importorskip("distributed")
    from geosuction.batch import check_scheduler_address

    with dask.config.set({"distributed.comm.tls.ca-file": "/no/such/ca.pem",
                          "distributed.comm.tls.client.cert": "/no/such/cert.pem"}):
        with pytest.raises(ValueError, match=r"TLS configuration cannot be loaded: .*No such file"):
            check_scheduler_address("tls://127.0.0.1:18786")


def _doc_commands(prefix: str) -> list[tuple[str, str]]:
    """Every command line starting with ``prefix`` in a fenced block of README.md or docs/, and
    every inline ```prefix ...``` with arguments in their prose."""
    root = Path(__file__).resolve().parents[1]
    found = []
    for doc in [root / "README.md", *sorted((root / "docs").glob("*.md"))]:
        fenced = False
        for line in doc.read_text(encoding="utf-8").splitlines():
            if line.lstrip().startswith("```"):
                fenced = not fenced
                continue
            if fenced and line.strip().startswith(prefix):
                found.append((doc.name, line.split("#")[0].strip()))
            elif not fenced:
                found += [(doc.name, m.group(1)) for m in re.finditer(rf"`({prefix} [^`]+)`", line)]
    return found


def test_every_dask_process_the_docs_start_listens_on_loopback():
    """Defect 10: ``dask worker`` without ``--host`` listens on every interface, and a scheduler
    runs whatever pickled code any client sends; the docs start them on 127.0.0.1 only."""
    schedulers, workers = _doc_commands("dask scheduler"), _doc_commands("dask worker")
    assert schedulers and workers
    for doc, cmd in schedulers:
        assert "--host 127.0.0.1" in cmd and "--dashboard-address 127.0.0.1:" in cmd, (doc, cmd)
    for doc, cmd in workers:
        assert "--host 127.0.0.1" in cmd, (doc, cmd)
        assert "--no-dashboard" in cmd or "--dashboard-address 127.0.0.1:" in cmd, (doc, cmd)
        assert re.search(r"(tcp|tls)://127\.0\.0\.1:\d+", cmd), (doc, cmd)
    text = (Path(__file__).resolve().parents[1] / "docs" / "datasets.md").read_text()
    assert "trusted" in text and "TLS" in text and "docs.dask.org" in text
