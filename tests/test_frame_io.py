"""Frame validation and the .npz schema."""

import json
import os

import numpy as np
import pytest

from geosuction import Frame, Intrinsics, read_frame, write_frame
from geosuction.io import atomic_path, write_json

from .conftest import REALDATA_REASON, realdata_files


def _arrays(h=24, w=32):
    return {
        "rgb": np.zeros((h, w, 3), np.uint8),
        "depth": np.full((h, w), 0.8, np.float32),
        "K": np.array([[100.0, 0, w / 2], [0, 100.0, h / 2], [0, 0, 1]]),
    }


def _save(tmp_path, **arrays):
    p = tmp_path / "f.npz"
    np.savez(p, **arrays)
    return p


def test_round_trip_keeps_every_field(tmp_path):
    a = _arrays()
    masks = np.zeros((2, 24, 32), bool)
    masks[0, 2:5, 2:5] = True
    masks[1, 10:20, 10:20] = True
    T = np.eye(4)
    T[:3, 3] = [0.1, 0.2, 0.3]
    frame = Frame(a["rgb"], a["depth"], Intrinsics.from_K(a["K"], 32, 24), masks=masks,
                  labels=("a", "b"), cam2base=T, timestamp_s=12.5, meta={"x": 1})
    path = write_frame(tmp_path / "rt.npz", frame)
    back = read_frame(path)
    np.testing.assert_array_equal(back.masks, masks)
    np.testing.assert_allclose(back.cam2base, T)
    np.testing.assert_allclose(back.intrinsics.K, a["K"])
    assert back.labels == ("a", "b") and back.timestamp_s == 12.5
    assert back.meta["file_meta"] == {"x": 1}


def test_depth_raw_with_scale(tmp_path):
    a = _arrays()
    del a["depth"]
    a["depth_raw"] = np.full((24, 32), 800, np.uint16)
    a["depth_scale"] = np.float64(0.001)
    f = read_frame(_save(tmp_path, **a))
    assert f.depth_m.dtype == np.float32
    np.testing.assert_allclose(f.depth_m, 0.8, rtol=1e-6)


def test_invalid_pixels_are_not_errors(tmp_path):
    a = _arrays()
    a["depth"][0, 0] = np.nan
    a["depth"][0, 1] = np.inf
    a["depth"][0, 2] = 0
    a["depth"][0, 3] = -1
    f = read_frame(_save(tmp_path, **a))
    assert not f.valid[0, :4].any() and f.valid[1:].all()


def test_unknown_keys_are_named_not_dropped_silently(tmp_path):
    f = read_frame(_save(tmp_path, **_arrays(), extra_thing=np.zeros(3)))
    assert f.meta["ignored_keys"] == ["extra_thing"]


@pytest.mark.parametrize(
    "change, match",
    [
        (lambda a: a.pop("rgb"), "missing key 'rgb'"),
        (lambda a: a.pop("K"), "missing key 'K'"),
        (lambda a: a.pop("depth"), r"missing key 'depth' \(or 'depth_raw'"),
        (lambda a: a.update(rgb=np.zeros((24, 32), np.uint8)), r"rgb must have shape \(H, W, 3\)"),
        (lambda a: a.update(rgb=np.zeros((24, 32, 3), np.float32)), "rgb must be uint8"),
        (lambda a: a.update(rgb=np.zeros((20, 32, 3), np.uint8)), "rgb is 20x32 but depth is 24x32"),
        (lambda a: a.update(depth=np.ones((24, 32), np.uint16)), "depth must be float metres"),
        (lambda a: a.update(depth=np.ones((24, 32, 1), np.float32)), r"depth must have shape \(H, W\)"),
        (lambda a: a.update(depth=np.full((24, 32), 800.0, np.float32)),
         "looks like millimetres stored as metres"),
        (lambda a: a.update(K=np.eye(2)), r"K must have shape \(3, 3\)"),
        (lambda a: a.update(K=np.diag([-100.0, 100.0, 1.0])), "focal length must be positive"),
        (lambda a: a.update(K=np.array([[100.0, 0, 500], [0, 100, 12], [0, 0, 1]])),
         "principal point"),
        (lambda a: a.update(K=np.array([[100.0, 3, 16], [0, 100, 12], [0, 0, 1]])), "skew"),
        (lambda a: a.update(masks=np.zeros((1, 10, 10), bool)),
         "masks have size 10x10 but the depth is 24x32"),
        (lambda a: a.update(masks=np.zeros((24, 32), bool)), r"masks must have shape \(N, H, W\)"),
        (lambda a: a.update(masks=np.full((1, 24, 32), 0.5)), "masks must be bool"),
        (lambda a: a.update(masks=np.zeros((2, 24, 32), bool), labels=np.array(["x"])),
         "labels has 1 entries but there are 2 masks"),
        (lambda a: a.update(cam2base=np.eye(3)), r"cam2base must have shape \(4, 4\)"),
        (lambda a: a.update(cam2base=np.diag([1.0, 1, -1, 1])), "not a proper rotation"),
        (lambda a: a.update(depth_raw=np.zeros((24, 32), np.uint16)), "both 'depth' and 'depth_raw'"),
    ],
)
def test_bad_input_names_the_problem(tmp_path, change, match):
    a = _arrays()
    change(a)
    with pytest.raises(ValueError, match=match) as info:
        read_frame(_save(tmp_path, **a))
    assert "\n" not in str(info.value) and str(info.value).startswith("f.npz")


def test_depth_raw_needs_scale(tmp_path):
    a = _arrays()
    del a["depth"]
    a["depth_raw"] = np.ones((24, 32), np.uint16)
    with pytest.raises(ValueError, match="depth_raw needs 'depth_scale'"):
        read_frame(_save(tmp_path, **a))


def test_not_an_npz_and_missing_file(tmp_path):
    p = tmp_path / "bad.npz"
    p.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="bad.npz"):
        read_frame(p)
    with pytest.raises(ValueError, match="no such frame file"):
        read_frame(tmp_path / "nope.npz")


def test_pickled_object_arrays_are_refused(tmp_path):
    a = _arrays()
    a["labels"] = np.array([{"x": 1}], dtype=object)
    a["masks"] = np.zeros((1, 24, 32), bool)
    with pytest.raises(ValueError, match="f.npz"):
        read_frame(_save(tmp_path, **a))


def test_atomic_write_leaves_no_partial_file(tmp_path):
    target = tmp_path / "out.json"
    write_json(target, {"ok": 1})
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("boom")
    assert json.loads(target.read_text()) == {"ok": 1}
    assert sorted(os.listdir(tmp_path)) == ["out.json"]
    with pytest.raises(ValueError, match="not JSON compliant|Out of range"):
        write_json(target, {"bad": float("nan")})
    assert json.loads(target.read_text()) == {"ok": 1}


def test_frame_checks_intrinsics_size():
    a = _arrays()
    with pytest.raises(ValueError, match="intrinsics are for 10x24"):
        Frame(a["rgb"], a["depth"], Intrinsics(100, 100, 5, 5, 10, 24))


@pytest.mark.realdata
@pytest.mark.skipif(not realdata_files(), reason=REALDATA_REASON)
@pytest.mark.parametrize("path", realdata_files(), ids=lambda p: p.stem)
def test_real_frames_load_unchanged(path):
    f = read_frame(path)
    raw = np.load(path)
    np.testing.assert_array_equal(f.depth_m, raw["depth"])
    np.testing.assert_array_equal(f.rgb, raw["rgb"])
    if "masks" in raw.files:
        assert f.n_objects == raw["masks"].shape[0]


@pytest.mark.parametrize("inflater", ["zlib-ng", "zlib"])
def test_large_deflated_members_inflate_side_by_side_with_either_library(tmp_path, monkeypatch,
                                                                          inflater):
    """Members over 1 MiB inflate on threads; the standard zlib gives the same arrays."""
    import zlib

    import geosuction.io as gio

    if inflater == "zlib":
        monkeypatch.setattr(gio, "_inflate_lib", zlib)
    rng = np.random.default_rng(0)
    h, w = 480, 640
    masks = np.zeros((6, h, w), bool)  # 1.8 MB: inflated beside the rgb
    for i in range(6):
        masks[i, 40 * i : 40 * i + 60, 50 : 50 + 80 * (i + 1)] = True
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    depth = (0.6 + 0.1 * rng.random((h, w))).astype(np.float32)
    frame = Frame(rgb, depth, Intrinsics(500.0, 500.0, w / 2, h / 2, w, h), masks=masks)
    back = read_frame(write_frame(tmp_path / "big.npz", frame))
    np.testing.assert_array_equal(back.masks, masks)
    np.testing.assert_array_equal(back.rgb, rgb)
    np.testing.assert_array_equal(back.depth_m, depth)
    assert back.masks.flags.writeable and back.rgb.flags.writeable
    # A corrupt large member still gives one line naming it, after the others finished.
    data = bytearray((tmp_path / "big.npz").read_bytes())
    at = data.find(b"masks.npy") + 200
    data[at : at + 64] = bytes(64)
    (tmp_path / "bad.npz").write_bytes(bytes(data))
    with pytest.raises(ValueError, match=r"^bad\.npz: ") as err:
        read_frame(tmp_path / "bad.npz")
    assert "\n" not in str(err.value)


def test_read_without_the_colour_gives_a_depth_only_frame(tmp_path):
    """rgb=False: the colour stream is not inflated; the frame is depth-only, rendered lazily."""
    from geosuction.frame import shade_depth

    a = _arrays()
    a["rgb"] = np.full((24, 32, 3), 200, np.uint8)
    a["depth"][5:10, 5:10] = 0.7
    p = _save(tmp_path, **a)
    f = read_frame(p, rgb=False)
    assert not f.has_rgb and f.meta["rgb_skipped"] is True
    assert "rgb" not in f.__dict__  # nothing rendered yet
    np.testing.assert_array_equal(f.rgb, shade_depth(f.depth_m, f.intrinsics))
    assert read_frame(p).has_rgb and not read_frame(p).meta.get("rgb_skipped")
    # A corrupt colour stream is not read, so it is not an error here (it is with rgb=True).
    import struct
    import zipfile

    big = _arrays(240, 320)  # a colour stream longer than what parsing its header reads
    big["rgb"] = np.random.default_rng(0).integers(0, 256, (240, 320, 3), dtype=np.uint8)
    bad = tmp_path / "bad_rgb.npz"
    np.savez_compressed(bad, **big)
    info = zipfile.ZipFile(bad).getinfo("rgb.npy")
    data = bytearray(bad.read_bytes())
    n_name, n_extra = struct.unpack("<HH", data[info.header_offset + 26 : info.header_offset + 30])
    end = info.header_offset + 30 + n_name + n_extra + info.compress_size
    data[end - 20] ^= 0x55  # inside the pixel data, past the .npy header
    bad.write_bytes(bytes(data))
    assert read_frame(bad, rgb=False).depth_m.shape == (240, 320)
    with pytest.raises(ValueError, match="bad_rgb.npz"):
        read_frame(bad)
    with pytest.raises(TypeError, match="rgb must be True or False"):
        read_frame(p, rgb="no")


def test_a_depth_only_frame_renders_once_and_survives_copies():
    import copy
    import pickle

    from geosuction.frame import shade_depth

    depth = np.full((24, 32), 0.8, np.float32)
    depth[3:9, 3:9] = 0.75
    f = Frame(None, depth, Intrinsics(100.0, 100.0, 16, 12, 32, 24))
    assert "rgb" not in f.__dict__ and not f.has_rgb
    g = pickle.loads(pickle.dumps(f))
    m = f.with_masks(np.ones((1, 24, 32), bool))
    assert "rgb" not in g.__dict__ and "rgb" not in m.__dict__
    expected = shade_depth(depth, f.intrinsics)
    for frame in (f, g, m, copy.deepcopy(f)):
        np.testing.assert_array_equal(frame.rgb, expected)
    assert f.rgb is f.rgb  # rendered once, then kept
    with pytest.raises(AttributeError, match="no attribute 'colour'"):
        f.colour  # noqa: B018
