"""RealSense adapter on recordings made here with pyrealsense2's software device.

No camera needed: each test builds a software device, records it with
``rs.recorder`` to a rosbag2 ``.db3`` file and plays it back through the
adapter. The recording helpers below use pyrealsense2 directly (not the
adapter's own ``write_recording``), so playback is checked against an
independent writer.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

rs = pytest.importorskip("pyrealsense2", reason="pyrealsense2 not installed (extra 'realsense')")

from geosuction.adapters import realsense as R
from geosuction.frame import Frame, Intrinsics

# depth grid and colour grid differ (as on a D455), 5 cm baseline along x
DEPTH_K = {"width": 96, "height": 72, "fx": 70.0, "fy": 70.0, "ppx": 48.0, "ppy": 36.0}
COLOR_K = {"width": 120, "height": 90, "fx": 80.0, "fy": 82.0, "ppx": 61.0, "ppy": 44.0}
BASELINE_M = 0.05
DEPTH_UNITS = 0.0001  # not the common 1 mm: the adapter must use the device's scale


def _intrinsics(k):
    i = rs.intrinsics()
    i.width, i.height = k["width"], k["height"]
    i.fx, i.fy, i.ppx, i.ppy = k["fx"], k["fy"], k["ppx"], k["ppy"]
    i.model = rs.distortion.none
    i.coeffs = [0.0] * 5
    return i


def _stream(kind, uid, fmt, bpp, k):
    vs = rs.video_stream()
    vs.type, vs.index, vs.uid = kind, 0, uid
    vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = k["width"], k["height"], 30, bpp, fmt
    vs.intrinsics = _intrinsics(k)
    return vs


def make_device(serial="SW0001", usb="3.2"):
    dev = rs.software_device()
    dev.register_info(rs.camera_info.name, "Software D455")
    dev.register_info(rs.camera_info.serial_number, serial)
    dev.register_info(rs.camera_info.usb_type_descriptor, usb)
    ds = dev.add_sensor("Stereo Module")
    cs = dev.add_sensor("RGB Camera")
    dp = ds.add_video_stream(_stream(rs.stream.depth, 0, rs.format.z16, 2, DEPTH_K), True)
    cp = cs.add_video_stream(_stream(rs.stream.color, 1, rs.format.rgb8, 3, COLOR_K), True)
    ds.add_read_only_option(rs.option.depth_units, DEPTH_UNITS)
    ext = rs.extrinsics()
    ext.rotation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]
    ext.translation = [BASELINE_M, 0.0, 0.0]
    dp.register_extrinsics_to(cp, ext)
    return dev, (ds, dp), (cs, cp)


def depth_pattern(k):
    """Plane at 1.0 m with a 0.8 m box over depth pixels rows 20..35, cols 30..55; frame k."""
    d = np.full((DEPTH_K["height"], DEPTH_K["width"]), 1.0, np.float64)
    d[20:36, 30:56] = 0.8
    d[0, :] = 0.0  # a row without depth
    d[10:13, 10:13] = 0.0  # holes, which hole filling fills
    d[50:53, 70:74] = 0.0
    return np.rint(d / DEPTH_UNITS).astype(np.uint16) + np.uint16(k)  # k * 0.1 mm drift


def colour_pattern(k):
    rgb = np.zeros((COLOR_K["height"], COLOR_K["width"], 3), np.uint8)
    rgb[..., 0] = 10 * k
    rgb[..., 1] = np.arange(COLOR_K["width"], dtype=np.uint8)[None, :]
    return rgb


def record_software(path, n_frames=4, t0_ms=5000.0):
    dev, (ds, dp), (cs, cp) = make_device()
    rec = rs.recorder(str(path), dev)
    ds.open(dp)
    cs.open(cp)
    ds.start(lambda f: None)
    cs.start(lambda f: None)
    for k in range(n_frames):
        for sensor, prof, pixels, bpp, width in (
            (ds, dp, depth_pattern(k), 2, DEPTH_K["width"]),
            (cs, cp, colour_pattern(k), 3, COLOR_K["width"]),
        ):
            vf = rs.software_video_frame()
            vf.pixels = np.ascontiguousarray(pixels)
            vf.bpp = bpp
            vf.stride = width * bpp
            vf.timestamp = t0_ms + k * 1000.0 / 30
            vf.domain = rs.timestamp_domain.system_time
            vf.frame_number = k
            vf.profile = prof.as_video_stream_profile()
            if bpp == 2:
                vf.depth_units = DEPTH_UNITS
            sensor.on_video_frame(vf)
    for s in (ds, cs):
        s.stop()
        s.close()
    rec.pause()
    del rec
    return path


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    return record_software(tmp_path_factory.mktemp("rs") / "run.db3")


def test_recorder_writes_rosbag2_sqlite(recording, tmp_path):
    assert recording.read_bytes()[:16] == b"SQLite format 3\x00"
    dev, _, _ = make_device()
    with pytest.raises(RuntimeError, match=r"\.db3"):
        rs.recorder(str(tmp_path / "old.bag"), dev)


def test_playback_frame_count_order_and_timestamps(recording):
    frames = list(R.iter_recording(recording))
    assert len(frames) == 4
    assert [int(f.rgb[0, 0, 0]) for f in frames] == [0, 10, 20, 30]
    np.testing.assert_allclose([f.timestamp_s for f in frames],
                               [5.0 + k / 30 for k in range(4)], atol=1e-6)
    assert [f.meta["frame_number"]["depth"] for f in frames] == [0, 1, 2, 3]
    assert len(list(R.iter_recording(recording, max_frames=2))) == 2


def test_playback_intrinsics_are_the_colour_streams(recording):
    f = next(R.iter_recording(recording))
    assert f.shape == (COLOR_K["height"], COLOR_K["width"])
    K = f.intrinsics
    assert (K.fx, K.fy, K.cx, K.cy, K.width, K.height) == (
        COLOR_K["fx"], COLOR_K["fy"], COLOR_K["ppx"], COLOR_K["ppy"], COLOR_K["width"],
        COLOR_K["height"])
    assert f.meta["depth_scale_m"] == pytest.approx(DEPTH_UNITS)


def test_depth_in_metres_and_aligned_to_colour(recording):
    f = next(R.iter_recording(recording))
    depth = f.depth_m
    assert depth.dtype == np.float32
    # the plane is at 1.0 m, the box at 0.8 m: metres from the device's 0.1 mm units
    vals = depth[depth > 0]
    np.testing.assert_allclose(np.unique(np.round(vals, 4)), [0.8, 1.0], atol=1e-6)
    # Independent reprojection of the box edges (depth pixels 30..55 x 20..35, z = 0.8 m)
    # into the colour camera, 5 cm to the side: u_c = fx_c (x + b) / z + cx_c.
    z = 0.8
    dk, ck = DEPTH_K, COLOR_K
    u_lo = ck["fx"] * ((29.5 - dk["ppx"]) * z / dk["fx"] + BASELINE_M) / z + ck["ppx"]
    u_hi = ck["fx"] * ((55.5 - dk["ppx"]) * z / dk["fx"] + BASELINE_M) / z + ck["ppx"]
    v_lo = ck["fy"] * ((19.5 - dk["ppy"]) * z / dk["fy"]) / z + ck["ppy"]
    v_hi = ck["fy"] * ((35.5 - dk["ppy"]) * z / dk["fy"]) / z + ck["ppy"]
    box = np.isclose(depth, 0.8, atol=1e-4)
    rows = np.flatnonzero(box.any(axis=1))
    cols = np.flatnonzero(box.any(axis=0))
    assert abs(cols.min() - u_lo) <= 1.0 and abs(cols.max() - u_hi) <= 1.0
    assert abs(rows.min() - v_lo) <= 1.0 and abs(rows.max() - v_hi) <= 1.0
    # the shift is real: without the baseline the box would start ~5.7 px further left
    u_no_baseline = ck["fx"] * ((29.5 - dk["ppx"]) / dk["fx"]) + ck["ppx"]
    assert cols.min() - u_no_baseline > 4.0
    # a point inside the box back-projects to its known 3-D position
    v, u = int(rows.mean()), int(cols.mean())
    x_colour = (u - ck["ppx"]) * z / ck["fx"]
    u_depth = (x_colour - BASELINE_M) * dk["fx"] / z + dk["ppx"]
    v_depth = ((v - ck["ppy"]) * z / ck["fy"]) * dk["fy"] / z + dk["ppy"]
    assert 29.5 <= u_depth <= 55.5 and 19.5 <= v_depth <= 35.5


def _capture_from_playback(path, settings):
    cfg = rs.config()
    cfg.enable_device_from_file(str(path), repeat_playback=False)
    pipe = rs.pipeline()
    cfg.resolve(rs.pipeline_wrapper(pipe)).get_device().as_playback().set_real_time(False)
    pipe.start(cfg)
    try:
        return R.capture_frame(settings, pipeline=pipe)
    finally:
        pipe.stop()


def test_capture_from_a_started_pipeline_with_averaging(recording):
    # A raw librealsense playback sometimes starts late (the adapter's iter_recording
    # handles that; this test drives the pipeline itself), so retry such starts.
    frame = None
    for _ in range(10):  # under load a late start repeats: up to ten tries
        try:
            frame = _capture_from_playback(recording, R.CaptureSettings(n_average=3))
        except R.RealSenseError as exc:  # a start that delivered nothing in time (load)
            if "no frames" not in str(exc):
                raise
            continue
        if frame.meta["frame_number"]["depth"] == 2:
            break
    assert frame is not None, "the playback never delivered a frame"
    # the pipeline's framesets (0,0), (1,1), (2,1): depth frames 0, 1, 2 averaged
    assert frame.meta["frame_number"]["depth"] == 2
    assert frame.meta["n_averaged"] == 3
    # frames 0, 1, 2 have +0, +1, +2 units of 0.1 mm on the 1.0 m plane: mean +0.1 mm
    plane = frame.depth_m[np.isclose(frame.depth_m, 1.0, atol=0.001)]
    assert plane.size > 1000
    np.testing.assert_allclose(plane, 1.0 + 1 * DEPTH_UNITS, atol=2e-6)


def test_average_frames_votes_on_validity():
    K = Intrinsics(50, 50, 2, 2, 4, 4)
    rgb = np.zeros((4, 4, 3), np.uint8)
    d1 = np.full((4, 4), 1.0, np.float32)
    d2 = d1.copy()
    d3 = d1.copy()
    d2[0, 0] = d3[0, 0] = 0.0  # seen once in three: invalid
    d3[1, 1] = 0.0  # seen twice: valid, mean of the two
    d2[1, 1] = 1.2
    avg = R.average_frames([Frame(rgb, d, K) for d in (d1, d2, d3)])
    assert avg.depth_m[0, 0] == 0.0
    assert avg.depth_m[1, 1] == pytest.approx(1.1)
    assert avg.depth_m[2, 2] == pytest.approx(1.0)


def test_filters_run_on_playback(recording):
    plain = next(R.iter_recording(recording))
    filled = next(R.iter_recording(recording, settings=R.CaptureSettings(
        spatial=True, hole_filling=True)))
    assert filled.shape == plain.shape
    # hole filling gives depth to the isolated holes
    assert (filled.depth_m > 0).sum() > (plain.depth_m > 0).sum()
    with pytest.raises(ValueError, match="temporal filter needs a live stream"):
        next(R.iter_recording(recording, settings=R.CaptureSettings(temporal=True)))


def test_write_recording_round_trip(tmp_path):
    K = Intrinsics(300.0, 310.0, 79.5, 60.25, 160, 120)
    rng = np.random.default_rng(0)
    frames = []
    for k in range(6):
        depth = rng.uniform(0.4, 1.5, (120, 160)).astype(np.float32)
        depth[k, :] = np.nan  # invalid pixels stay invalid (0)
        rgb = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
        frames.append(Frame(rgb, depth, K, timestamp_s=1000.0 + 0.1 * k))
    path = R.write_recording(tmp_path / "synthetic.db3", frames, depth_scale_m=0.0005)
    back = list(R.iter_recording(path))
    assert len(back) == 6
    for f, g in zip(frames, back):
        np.testing.assert_array_equal(g.rgb, f.rgb)
        assert g.intrinsics == K
        ok = np.isfinite(f.depth_m)
        assert np.all(g.depth_m[~ok] == 0)
        np.testing.assert_allclose(g.depth_m[ok], f.depth_m[ok], atol=0.00025 + 1e-6)
        assert g.timestamp_s == pytest.approx(f.timestamp_s, abs=1e-6)
    assert list(tmp_path.iterdir()) == [path]  # no temporary left behind


def test_write_recording_rejects_bad_input(tmp_path):
    K = Intrinsics(50, 50, 2, 2, 4, 4)
    f = Frame(np.zeros((4, 4, 3), np.uint8), np.full((4, 4), 1.0, np.float32), K)
    with pytest.raises(ValueError, match=r"must end in \.db3"):
        R.write_recording(tmp_path / "x.bag", [f])
    with pytest.raises(ValueError, match="frames is empty"):
        R.write_recording(tmp_path / "x.db3", [])
    with pytest.raises(ValueError, match="does not fit uint16"):
        R.write_recording(tmp_path / "x.db3", [f], depth_scale_m=1e-5)
    stamped = f.replace(timestamp_s=5.0)
    with pytest.raises(ValueError, match="frame 1: timestamp_s 5.0 is not after"):
        R.write_recording(tmp_path / "x.db3", [stamped, stamped])
    assert not (tmp_path / "x.db3").exists()


def test_playback_errors(tmp_path):
    with pytest.raises(ValueError, match="recording not found"):
        list(R.iter_recording(tmp_path / "missing.db3"))
    with pytest.raises(ValueError, match=r"\.db3 or \.bag"):
        list(R.iter_recording(tmp_path / "frame.npz"))
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"not a bag")
    with pytest.raises(R.RealSenseError, match="cannot play junk.bag"):
        list(R.iter_recording(junk))


class FakeContext:
    """A context whose devices are software devices (they answer get_info/query_sensors)."""

    def __init__(self, *devices):
        self.devices = devices

    def query_devices(self):
        return list(self.devices)


def test_device_errors_are_clear():
    with pytest.raises(R.RealSenseError, match="no RealSense device found"):
        R.check_device(R.CaptureSettings(), FakeContext())
    a, _, _ = make_device("111")
    b, _, _ = make_device("222")
    with pytest.raises(R.RealSenseError, match="no RealSense device with serial 333; "
                                               "connected: 111, 222"):
        R.check_device(R.CaptureSettings(serial="333"), FakeContext(a, b))
    with pytest.raises(R.RealSenseError, match="several RealSense devices"):
        R.check_device(R.CaptureSettings(), FakeContext(a, b))
    slow, _, _ = make_device("444", usb="2.1")
    with pytest.raises(R.RealSenseError, match="USB 2.1, which lacks the bandwidth"):
        R.check_device(R.CaptureSettings(serial="444"), FakeContext(slow))
    # the software device offers depth 96x72 and colour 120x90 at 30 fps only
    with pytest.raises(R.RealSenseError, match="does not offer depth at 848x480 30 fps; "
                                               "it offers e.g. 96x72@30"):
        R.check_device(R.CaptureSettings(serial="222"), FakeContext(a, b))
    # depth matches there but colour does not: the colour stream is named
    with pytest.raises(R.RealSenseError, match="does not offer color at 96x72"):
        R.check_device(R.CaptureSettings(serial="111", width=96, height=72), FakeContext(a, b))
    assert [d["serial"] for d in R.list_devices(FakeContext(a, b))] == ["111", "222"]


def test_settings_validation():
    with pytest.raises(ValueError, match="n_average must be a positive integer"):
        R.CaptureSettings(n_average=0)
    with pytest.raises(ValueError, match="warmup_frames"):
        R.CaptureSettings(warmup_frames=-1)
    with pytest.raises(ValueError, match="seconds must be positive"):
        R.record("x.db3", 0)


def test_missing_extra_names_the_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    with pytest.raises(ImportError, match=r"pip install 'geosuction\[realsense\]'"):
        R.list_devices()


def test_core_import_does_not_load_hardware_modules():
    code = (
        "import sys, geosuction\n"
        "bad = [m for m in ('pyrealsense2', 'rtde_control', 'rtde_receive', 'rtde_io',"
        " 'geosuction.adapters.realsense', 'geosuction.adapters.ur', 'geosuction.cell')"
        " if m in sys.modules]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


@pytest.mark.realdata
def test_real_realsense_frame_survives_a_recording_and_scores(tmp_path):
    """A real D435 frame (ClearGrasp) through a .db3 recording and back, then scored."""
    from geosuction.io import read_frame
    from geosuction.pipeline import score_frame

    from .conftest import REALDATA_REASON, realdata_files

    files = [f for f in realdata_files() if f.name == "cleargrasp_d435_080_opaque.npz"]
    if not files:
        pytest.skip(REALDATA_REASON)
    real = read_frame(files[0])
    real = real.replace(masks=None, labels=None, depth_m=np.nan_to_num(real.depth_m, nan=0.0))
    path = R.write_recording(tmp_path / "real.db3", [real, real])
    back = list(R.iter_recording(path))
    assert len(back) == 2
    f = back[0]
    assert f.intrinsics == real.intrinsics
    np.testing.assert_array_equal(f.rgb, real.rgb)
    ok = real.depth_m > 0
    np.testing.assert_array_equal(f.depth_m > 0, ok)
    np.testing.assert_allclose(f.depth_m[ok], real.depth_m[ok], atol=0.0005 + 1e-6)
    result = score_frame(f, method="sobel", rng=0)
    reference = score_frame(real, method="sobel", rng=0)
    assert result.n_grasps == reference.n_grasps and result.n_grasps > 0
