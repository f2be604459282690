"""geosuction.batch: many frames on a local pool and a Dask LocalCluster, equal to serial."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from geosuction import Intrinsics, read_frame, score_frame, write_frame
from tools.analytic import Box, Plane, Sphere, make_frame
from geosuction.batch import (FrameReport, expand_sources, frame_name, frame_seed, iter_sources,
                              score_frames)

K = Intrinsics(300.0, 300.0, 79.5, 59.5, 160, 120)
METHODS = ("sobel", "ransac")  # ransac draws random numbers: the seeds are exercised


def _scene(k: int):
    """Four different noisy scenes (a box and a sphere, moved by k)."""
    return make_frame([Plane((0, 0, -1.0), 0.6),
                       Box((-0.03 + 0.005 * k, 0, 0.57), (0.04, 0.04, 0.06)),
                       Sphere((0.04, 0.01 * k - 0.01, 0.57), 0.025)],
                      K, noise_m=0.0005, rng=k)


@pytest.fixture(scope="module")
def frame_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("frames")
    for k in range(4):
        write_frame(d / f"f{k}.npz", _scene(k))
    return d


def _strip(report: FrameReport) -> list[dict]:
    """The results without timings (wall-clock) for comparison."""
    out = []
    for r in report.results:
        d = r.to_dict()
        d.pop("timings_ms")
        for o in d["objects"]:
            o.pop("timings_ms")
        out.append(d)
    return out


@pytest.fixture(scope="module")
def serial(frame_dir):
    reports = list(score_frames(frame_dir, method=METHODS, workers=1, rng=3))
    assert [r.frame_id for r in reports] == [str(frame_dir / f"f{k}.npz") for k in range(4)]
    assert all(r.error is None and len(r.results) == 2 for r in reports)
    return {r.frame_id: _strip(r) for r in reports}


def test_two_process_pool_equals_serial(frame_dir, serial):
    reports = list(score_frames(frame_dir, method=METHODS, workers=2, rng=3))
    assert [r.frame_id for r in reports] == list(serial)  # ordered by default
    assert {r.frame_id: _strip(r) for r in reports} == serial


def test_unordered_yields_every_frame_once(frame_dir, serial):
    reports = list(score_frames(sorted(frame_dir.glob("*.npz")), method=METHODS, workers=2,
                                rng=3, ordered=False))
    assert sorted(r.frame_id for r in reports) == sorted(serial)
    assert {r.frame_id: _strip(r) for r in reports} == serial


def test_dask_local_cluster_equals_serial(frame_dir, serial):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address="127.0.0.1:0") as cluster, \
            distributed.Client(cluster) as client:
        reports = list(score_frames(str(frame_dir / "*.npz"), method=METHODS, rng=3,
                                    executor=client.get_executor()))
        # both workers took part
        assert len(cluster.workers) == 2
        # the scheduler, the workers and the dashboard listen on loopback only (issue 22)
        info = client.scheduler_info()
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        assert info["workers"] and all(a.startswith("tcp://127.0.0.1:") for a in info["workers"])
        assert "://127.0.0.1:" in cluster.dashboard_link
    assert {r.frame_id: _strip(r) for r in reports} == serial


def test_a_frame_scores_the_same_alone_among_others_and_elsewhere(frame_dir, serial, tmp_path):
    moved = write_frame(tmp_path / "f2.npz", read_frame(frame_dir / "f2.npz"))
    (alone,) = score_frames(moved, method=METHODS, workers=1, rng=3)
    here, there = _strip(alone), serial[str(frame_dir / "f2.npz")]
    assert [h.pop("source") for h in here] == [str(moved)] * 2
    assert here == [{k: v for k, v in t.items() if k != "source"} for t in there]
    # and it is exactly score_frame with the frame's seed
    direct = score_frame(read_frame(moved), method="ransac", rng=frame_seed(3, "f2.npz"))
    assert alone.results[1].to_dict()["objects"][0]["grasp"] == \
        direct.to_dict()["objects"][0]["grasp"]


def test_seeds_differ_between_frames_and_depend_on_rng():
    a, b = frame_seed(0, "x/a.npz"), frame_seed(0, "y/b.npz")
    assert a.generate_state(2).tolist() != b.generate_state(2).tolist()
    assert frame_seed(0, "x/a.npz").generate_state(2).tolist() == \
        frame_seed(0, "/mnt/other/a.npz").generate_state(2).tolist()
    assert frame_seed(1, "a.npz").generate_state(2).tolist() != a.generate_state(2).tolist()


def test_results_are_small_without_maps(frame_dir):
    (small,) = score_frames([frame_dir / "f0.npz"], workers=1)
    assert small.results[0].score_map is None and small.results[0].masks is None
    (full,) = score_frames([frame_dir / "f0.npz"], workers=1, keep_maps=True)
    assert full.results[0].score_map.shape == (120, 160)
    assert len(pickle.dumps(small)) < 20_000 < len(pickle.dumps(full))


def test_frames_and_pairs_are_sources(frame_dir, serial):
    frame = read_frame(frame_dir / "f1.npz")
    pairs = (pair for pair in [("f1.npz", frame)])  # a lazy dataset-style iterator
    (rep,) = score_frames(pairs, method=METHODS, workers=1, rng=3)
    assert rep.frame_id == "f1.npz" and _strip(rep)[0]["objects"] == \
        serial[str(frame_dir / "f1.npz")][0]["objects"]


def test_bad_sources_are_reports_not_exceptions(frame_dir, tmp_path):
    bad = tmp_path / "bad.npz"
    np.savez(bad, rgb=np.zeros((4, 4, 3), np.uint8))
    (tmp_path / "empty").mkdir()
    source = [bad, tmp_path / "missing.npz", str(tmp_path / "nothing*.npz"), tmp_path / "empty",
              frame_dir / "f0.npz"]
    reports = list(score_frames(source, workers=2))
    errors = [r.error for r in reports]
    assert "missing key 'K'" in errors[0]
    assert "no such frame file" in errors[1]
    assert "no frame files match" in errors[2]
    assert "no .npz, .db3 or .bag files" in errors[3]
    assert errors[4] is None and reports[4].results[0].n_grasps == 2


def test_misuse_raises_before_any_frame(frame_dir):
    with pytest.raises(ValueError, match="method must be one of"):
        score_frames(frame_dir, method="sobol")
    with pytest.raises(ValueError, match="workers must be a positive int"):
        score_frames(frame_dir, workers=0)
    with pytest.raises(TypeError, match="executor must be a concurrent.futures.Executor"):
        score_frames(frame_dir, executor=object())
    with pytest.raises(TypeError, match="single Frame"):
        score_frames(read_frame(frame_dir / "f0.npz"))
    with pytest.raises(ValueError, match="rng must be"):
        score_frames(frame_dir, rng=-1)


def test_ids_names_and_listing(frame_dir):
    pairs = expand_sources([frame_dir, str(frame_dir / "f[01].npz")])
    assert [frame_name(fid) for fid, _ in pairs] == ["f0", "f1", "f2", "f3", "f0", "f1"]
    assert frame_name("run.db3#12") == "run#12" and frame_name("-") == "stdin"
    assert len(list(iter_sources(frame_dir))) == 4
