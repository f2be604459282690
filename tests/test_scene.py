"""Scene geometry (support plane, offline segmenter) and local RANSAC on analytic scenes."""

import cv2
import numpy as np
import pytest

from geosuction import Intrinsics, depth_to_points
from tools.analytic import (
    Box,
    Cylinder,
    Plane,
    Sphere,
    make_frame,
    open_shelf,
    render,
    rotation_matrix,
    table_in_room,
)
from geosuction.methods.ransac import local_ransac
from geosuction.scene import depth_edges, fit_support_plane, segment_objects

from .conftest import REALDATA_REASON, read_real_frame, realdata_files

K = Intrinsics(300.0, 300.0, 119.5, 89.5, 240, 180)


def test_support_plane_ignores_objects_and_is_seeded():
    n = rotation_matrix((1, 0, 0), np.radians(20)) @ np.array([0, 0, -1.0])
    prims = [Plane(tuple(n), 0.7), Box((0.0, 0.0, 0.6), (0.15, 0.1, 0.08))]
    depth, ids = render(prims, K)
    points, valid = depth_to_points(depth, K)
    plane = fit_support_plane(points[valid], rng=3)
    assert plane is not None and abs(plane.normal @ n) > 0.9999
    assert plane.normal @ points[valid].mean(axis=0) < 0  # faces the camera
    again = fit_support_plane(points[valid], rng=3)
    np.testing.assert_array_equal(plane.normal, again.normal)


def test_no_plane_in_a_sphere_cloud():
    depth, _ = render([Sphere((0, 0, 0.5), 0.2)], K)
    points, valid = depth_to_points(depth, K)
    assert fit_support_plane(points[valid], inlier_tol_m=0.002, rng=0) is None
    assert fit_support_plane(np.zeros((2, 3))) is None


def test_local_ransac_on_tilted_plane_is_exact():
    n = rotation_matrix((0, 1, 0), np.radians(30)) @ np.array([0, 0, -1.0])
    depth, _ = render([Plane(tuple(n), 0.5)], K)
    points, valid = depth_to_points(depth, K)
    normals, rms, ok = local_ransac(points, valid, radius_m=0.0075, window_radius_px=6,
                                    inlier_tol_m=0.001, n_hypotheses=20, rng=0)
    assert ok[10:-10, 10:-10].all()
    assert np.abs(normals[ok] @ n).min() > 1 - 1e-4
    assert rms[ok].max() < 1e-6


def test_local_ransac_rms_grows_with_noise():
    depth, _ = render([Plane((0, 0, -1.0), 0.5)], K)
    rng = np.random.default_rng(0)
    rms_by_noise = []
    for sigma in (0.0002, 0.001):
        noisy = depth + rng.normal(0, sigma, depth.shape).astype(np.float32)
        points, valid = depth_to_points(noisy, K)
        _, rms, ok = local_ransac(points, valid, radius_m=0.0075, window_radius_px=6,
                                  inlier_tol_m=0.003, rng=0)
        rms_by_noise.append(np.median(rms[ok]))
    assert rms_by_noise[0] < 0.5e-3 < rms_by_noise[1]


@pytest.mark.parametrize("stride", [2, 3])
def test_strided_ransac_fills_every_valid_pixel_with_the_planes_values(stride):
    n = rotation_matrix((1, 1, 0), np.radians(35)) @ np.array([0, 0, -1.0])
    depth, _ = render([Plane(tuple(n), 0.5)], K)
    rng = np.random.default_rng(4)
    depth = depth + rng.normal(0, 0.0004, depth.shape).astype(np.float32)
    points, valid = depth_to_points(depth, K)
    normals, rms, ok = local_ransac(points, valid, radius_m=0.0075, window_radius_px=6,
                                    inlier_tol_m=0.002, stride=stride, rng=0)
    assert ok[valid].all()
    # The filled values are the plane's: normals (each from one noisy triplet) a few
    # degrees off, facing the camera, and an RMS of the order of the noise.
    inner = np.zeros_like(ok)
    inner[10:-10, 10:-10] = True
    err = np.degrees(np.arccos(np.clip(np.abs(normals[inner] @ n), 0, 1)))
    assert np.median(err) < 5 and np.percentile(err, 95) < 12
    assert (np.einsum("ij,ij->i", normals[ok], points[ok]) < 0).all()
    assert 0.0001 < np.median(rms[inner]) < 0.0006


def test_depth_edges_mark_steps():
    depth = np.full((10, 10), 0.5, np.float32)
    depth[:, 5:] = 0.4
    e = depth_edges(depth, np.ones((10, 10), bool))
    assert e[:, 4:6].all() and not e[:, :4].any() and not e[:, 6:].any()


def test_offline_segmentation_separates_touching_objects():
    prims = [Plane((0, 0, -1.0), 0.7),
             Box((-0.05, 0.0, 0.65), (0.08, 0.08, 0.1)),
             Box((0.035, 0.0, 0.62), (0.08, 0.08, 0.16)),  # touching, taller
             Sphere((0.0, 0.1, 0.66), 0.03)]
    frame = make_frame(prims, K, noise_m=0.0003, rng=0)
    points, valid = depth_to_points(frame.depth_m, K)
    masks, plane = segment_objects(points, valid, rng=0)
    assert plane is not None and masks.shape[0] == 3
    truth = frame.masks
    for t in truth:
        iou = max((m & t).sum() / (m | t).sum() for m in masks)
        assert iou > 0.8
    assert not (masks.sum(axis=0) > 1).any()  # disjoint


def _bin(box_center=(0.0, 0.0, 0.66), box_size=(0.08, 0.06, 0.08), flare_deg=20.0):
    """A tote: floor at z = 0.7 m, four walls flaring outward, one box inside."""
    t = np.tan(np.radians(flare_deg))
    walls = [Plane((1.0, 0.0, t), -(0.12 + 0.7 * t)), Plane((-1.0, 0.0, t), -(0.12 + 0.7 * t)),
             Plane((0.0, 1.0, t), -(0.09 + 0.7 * t)), Plane((0.0, -1.0, t), -(0.09 + 0.7 * t))]
    return [Plane((0, 0, -1.0), 0.7), Box(box_center, box_size), *walls]


def test_flat_tabletop_with_nothing_on_it_returns_no_object():
    n = rotation_matrix((1, 0, 0), np.radians(20)) @ np.array([0, 0, -1.0])
    frame = make_frame([Plane(tuple(n), 0.7)], K, noise_m=0.0008, rng=1)
    points, valid = depth_to_points(frame.depth_m, K)
    masks, plane = segment_objects(points, valid, rng=0)
    assert plane is not None and abs(plane.normal @ n) > 0.999
    assert masks.shape[0] == 0


def test_box_in_a_bin_returns_the_box_and_not_the_walls():
    frame = make_frame(_bin(), K, object_ids=[1], noise_m=0.0004, rng=2)
    _, ids = render(_bin(), K)
    points, valid = depth_to_points(frame.depth_m, K)
    masks, plane = segment_objects(points, valid, rng=0)
    assert plane is not None and abs(plane.normal[2]) > 0.999  # the floor, not a wall
    assert (ids >= 2).mean() > 0.15  # the walls are a good part of the view
    assert masks.shape[0] == 1
    box = frame.masks[0]
    assert (masks[0] & box).sum() / (masks[0] | box).sum() > 0.8
    assert not (masks[0] & (ids >= 2)).any()
    # The old rule (one plane, every component above it) returned the walls too.
    old, _ = segment_objects(points, valid, rng=0, max_walls=0, keep_cut_off=True)
    assert old.shape[0] > 1


def test_a_box_seen_on_two_faces_is_one_object():
    R = rotation_matrix((1, 0, 0), np.radians(35))
    prims = [Plane((0, 0, -1.0), 0.7), Box((0.0, 0.0, 0.64), (0.1, 0.08, 0.08), R)]
    frame = make_frame(prims, K, noise_m=0.0003, rng=3)
    points, valid = depth_to_points(frame.depth_m, K)
    masks, _ = segment_objects(points, valid, rng=0)
    assert masks.shape[0] == 1  # a convex edge does not split an object
    t = frame.masks[0]
    assert (masks[0] & t).sum() / (masks[0] | t).sum() > 0.8


def test_workspace_box_excludes_an_object_outside_it():
    from geosuction.workspace import Workspace

    prims = [Plane((0, 0, -1.0), 0.7), Box((-0.1, 0.0, 0.66), (0.06, 0.06, 0.08)),
             Box((0.1, 0.0, 0.66), (0.06, 0.06, 0.08))]
    frame = make_frame(prims, K, noise_m=0.0003, rng=4)
    points, valid = depth_to_points(frame.depth_m, K)
    both, _ = segment_objects(points, valid, rng=0)
    assert both.shape[0] == 2
    ws = Workspace(box_min_m=(-0.3, -0.3, 0.3), box_max_m=(0.0, 0.3, 0.8))
    masks, _ = segment_objects(points, valid, rng=0, workspace=ws)
    assert masks.shape[0] == 1
    left = frame.masks[0]
    assert (masks[0] & left).sum() / (masks[0] | left).sum() > 0.8


def test_segmentation_of_non_finite_window_means_warns_nothing():
    # The fuzzer's seed 3 (10,000 frames x 3 methods): frames 2272, 2623, 3374 and 7399 (no
    # masks; denormal, tiny and infinite depths) raised RuntimeWarning in the crease normals.
    from tools import fuzz

    for start in (2623, 7399):
        report = fuzz.run(1, ["sobel"], seed=3, start=start)
        assert report.frames == 1 and report.failures == [], report.failures


def test_a_thin_box_on_a_floor_strewn_with_flat_things_is_found():
    # Seven flat things 3-8 mm thick cover much of the floor, and a 12 mm box lies among them.
    # RANSAC's 1 cm band holds them all: its residuals made the floor's "noise" millimetres and
    # its threshold too high for the box. The floor refitted on its own peak, with its noise
    # from the heights below the peak (nothing lies below the floor), finds the box.
    centres = [(-0.15, -0.1), (-0.05, -0.1), (0.05, -0.1), (0.15, -0.1), (-0.15, 0.1),
               (-0.05, 0.1), (0.15, 0.1)]
    prims = [Plane((0, 0, -1.0), 0.7)]
    for i, (x, y) in enumerate(centres):
        t = 0.003 + 0.0008 * i
        prims.append(Box((x, y, 0.7 - t / 2), (0.09, 0.08, t)))
    prims.append(Box((0.06, 0.09, 0.694), (0.06, 0.05, 0.012)))
    frame = make_frame(prims, K, object_ids=[len(prims) - 1], noise_m=0.0003, rng=1)
    _, ids = render(prims, K)
    points, valid = depth_to_points(frame.depth_m, K)
    masks, plane = segment_objects(points, valid, rng=0)
    assert plane is not None and abs(plane.offset_m - 0.7) < 5e-4  # the floor, not the layer
    box = frame.masks[0]
    assert max((m & box).sum() / (m | box).sum() for m in masks) > 0.8
    assert not (masks.any(axis=0) & (ids == 0)).any()  # nothing of the floor itself


@pytest.mark.realdata
@pytest.mark.skipif(not realdata_files(), reason=REALDATA_REASON)
def test_real_table_floor_does_not_depend_on_the_seed():
    # m2t2_real_01: two refit steps left the floor 0.04-0.51 mm apart over four seeds (enough
    # to move a piece across a threshold); iterated to its fixed point, within 0.01 mm.
    f = read_real_frame("m2t2_real_01")
    points, valid = depth_to_points(f.depth_m, f.intrinsics)
    planes = [segment_objects(points, valid, rng=seed)[1] for seed in range(4)]
    offsets = [p.offset_m for p in planes]
    assert max(offsets) - min(offsets) < 1e-5
    assert min(abs(p.normal @ planes[0].normal) for p in planes) > 1 - 1e-8


def test_a_surface_seen_edge_on_is_not_an_object():
    # A plate tilted 75 degrees: seen from above its face is at 75 degrees to the line of
    # sight, like the veil of flying pixels between a robot finger and the table. A box
    # beside it is kept; with the limit at 89 degrees the plate comes back.
    tilt = rotation_matrix((1, 0, 0), np.radians(75))
    prims = [Plane((0, 0, -1.0), 0.7), Box((-0.07, 0.0, 0.66), (0.06, 0.06, 0.08)),
             Box((0.07, 0.0, 0.67), (0.06, 0.06, 0.004), tilt)]
    frame = make_frame(prims, K, noise_m=0.0003, rng=5)
    points, valid = depth_to_points(frame.depth_m, K)
    box, plate = frame.masks
    masks, _ = segment_objects(points, valid, rng=0)
    assert masks.shape[0] == 1 and (masks[0] & box).sum() / (masks[0] | box).sum() > 0.9
    masks, _ = segment_objects(points, valid, rng=0, veil_deg=89.0)
    assert masks.shape[0] == 2
    assert max((m & plate).sum() / (m | plate).sum() for m in masks) > 0.8


def _shelf(box_w: float = 0.3, box_z: float = 0.6) -> tuple[np.ndarray, np.ndarray]:
    """A shelf bin seen from the front through its frame (0.33 m from the camera), 0.4 mm
    noise: the back wall at 0.75 m, a box ``box_w`` wide (0.3: as the opening), 8 cm deep, its
    centre at ``box_z`` (0.6: standing 11-19 cm before the wall)
    on a floor that gives no depth (polished metal), a 1.5 cm panel on the wall. Returns
    ``depth (H, W)`` metres and the primitive ``ids`` (0 the wall, 1 the floor, 2 the box,
    3 the panel, 4-7 the frame)."""
    prims = [Plane((0, 0, -1.0), 0.75), Plane((0, -1.0, 0), 0.08),
             Box((0.0, 0.04, box_z), (box_w, 0.08, 0.08)),
             Box((0.04, -0.06, 0.7425), (0.06, 0.04, 0.015)),
             Box((0.0, -0.13, 0.35), (0.5, 0.14, 0.04)),
             Box((0.0, 0.13, 0.35), (0.5, 0.14, 0.04)),
             Box((-0.12, 0.0, 0.35), (0.1, 0.4, 0.04)),
             Box((0.12, 0.0, 0.35), (0.1, 0.4, 0.04))]
    depth, ids = render(prims, K)
    noise = np.random.default_rng(7).normal(0.0, 0.0004, depth.shape)
    return np.where(ids == 1, 0.0, depth + noise).astype(np.float32), ids


def test_before_a_back_wall_an_object_seen_beside_it_need_not_lie_over_it():
    # Seen through the shelf's frame, the back wall is the support with least behind it and
    # the shelf floor gives no depth. The wall is seen only above the box, so the box's
    # centroid, seen along the wall's normal, lies 4 cm beyond the wall's visible extent;
    # standing clear before the wall and seen beside it, it is an object. The panel 1.5 cm
    # proud of the wall, touching it, is the wall's relief. The frame is cut off by the view.
    depth, ids = _shelf()
    points, valid = depth_to_points(depth, K)
    masks, plane = segment_objects(points, valid, rng=0)
    assert plane is not None and abs(plane.normal[2]) > 0.999
    assert abs(plane.offset_m - 0.75) < 1e-3  # the back wall
    assert masks.shape[0] == 1
    box = ids == 2
    assert (masks[0] & box).sum() / (masks[0] | box).sum() > 0.8
    assert not (masks.any(axis=0) & ((ids == 0) | (ids >= 3))).any()  # no wall, relief, frame


def test_before_a_back_wall_a_box_with_its_mirror_image_hanging_below_is_clear_of_the_wall():
    # A polished floor gives no depth but the box's mirror image in it: a tail hanging below
    # the box, bending back to 15 mm before the wall (on a real shelf view, 3.8 % of the
    # box's pixels came within 35 mm of the wall that way). The box still stands clear of
    # the wall: its lowest 5 %, not 2 %, decide (scene.CLEAR_PCT).
    depth, ids = _shelf(box_w=0.12, box_z=0.66)
    box = ids == 2
    rows, cols = np.flatnonzero(box.any(axis=1)), np.flatnonzero(box.any(axis=0))
    depth[rows[-1] + 1:, cols[0]:cols[-1] + 1] = 0.0  # the floor and the beam below: no depth
    c, z = (cols[0] + cols[-1]) // 2, float(np.median(depth[rows[-1], cols[0] + 3:cols[-1] - 3]))
    tail = np.zeros_like(box)
    for i in range(27):  # bending back smoothly (no step beyond the cut), then level
        z = min(z + min(0.0085, 0.002 * (i + 1)), 0.735)
        depth[rows[-1] + 1 + i, c - 3:c + 3] = z
        tail[rows[-1] + 1 + i, c - 3:c + 3] = True
    points, valid = depth_to_points(depth, K)
    masks, plane = segment_objects(points, valid, rng=0)
    assert plane is not None and abs(plane.offset_m - 0.75) < 1e-3  # the back wall
    near = (np.abs(points[..., 2] - 0.75) < 0.035) & tail
    assert 0.02 < near.sum() / (box | tail).sum() < 0.05  # within 35 mm: between 2 and 5 %
    assert masks.shape[0] == 1
    assert (masks[0] & box).sum() / (masks[0] | box).sum() > 0.8
    assert not (masks.any(axis=0) & ~tail & ((ids == 0) | (ids >= 3))).any()


def test_before_a_back_wall_a_book_leaning_on_a_side_wall_is_an_object_a_plumb_one_is_not():
    # Bins are built plumb; a steep surface off plumb by 5-45 degrees, running from the front
    # of the bin to its back, leans on the unseen floor: an object, though seen edge-on like
    # a veil and with no foot seen. Standing plumb against the wall it looks like the wall.
    # Plumb is gravity's: from the camera pose, else from the back wall's outline (square to
    # gravity; a rolled camera shows plumb walls off plumb, test below). The side walls,
    # plumb and square to the back wall, are support: the book is cut from the wall it leans
    # on (before they were, 8 degrees of lean was too little to tell the two apart).
    for lean, with_pose, found in ((15.0, True, True), (0.0, True, False), (15.0, False, True),
                                   (0.0, False, False), (8.0, True, True), (8.0, False, True),
                                   (3.0, False, False)):
        depth, ids, cam2base = open_shelf(K, lean_deg=lean)
        points, valid = depth_to_points(depth, K)
        masks, plane = segment_objects(points, valid, rng=0,
                                       cam2base=cam2base if with_pose else None)
        assert plane is not None and abs(plane.offset_m - 0.75) < 2e-3  # the back wall
        book = ids == 5
        on_book = [m for m in masks if (m & book).sum() > 0.1 * m.sum()]
        assert len(on_book) == int(found), (lean, with_pose)
        if found:
            assert (on_book[0] & book).sum() > 0.4 * book.sum()
            assert (on_book[0] & book).sum() > 0.98 * on_book[0].sum()  # no side wall
        assert not (masks.any(axis=0) & ((ids == 0) | (ids == 4) | (ids >= 6))).any()


def test_before_a_back_wall_a_book_held_up_by_nothing_is_no_object():
    # What stands on the unseen floor reaches down to it: its lowest point lies below the
    # middle of the back wall's visible height. A short book leaning on the side wall is
    # found on the floor, and not when it hangs 9 cm above it (its foot then 1 cm above the
    # bin's middle), as a panel's relief high in a real bin does.
    for lift, found in ((0.0, True), (0.09, False)):
        depth, ids, cam2base = open_shelf(K, lean_deg=15.0, book_h=0.06, lift_m=lift)
        points, valid = depth_to_points(depth, K)
        for pose in (cam2base, None):
            masks, _ = segment_objects(points, valid, rng=0, cam2base=pose)
            on_book = [m for m in masks if (m & (ids == 5)).sum() > 0.5 * m.sum()]
            assert len(on_book) == int(found), (lift, pose is None)
            assert not (masks.any(axis=0) & (ids != 5)).sum() > 0.02 * masks.sum()


def test_before_a_back_wall_a_piece_within_a_centimetre_of_a_side_wall_is_the_walls_own():
    # A side wall's front edge or a bend in it is left over by the wall fit and may lean
    # a few degrees: a thin plate (3 mm, 10 cm tall, 5.5 degrees) whose top is 1 mm off the
    # left wall holds its face's centroid 0.9 cm before the wall, and is no object. The
    # same plate 1.5 cm off the wall leans on it, and is found (books on the shelf views:
    # 1.8-3.7 cm).
    for gap, found in ((0.001, False), (0.015, True)):
        depth, ids, cam2base = open_shelf(K, lean_deg=5.5, book_h=0.10, book_t=0.003,
                                          book_gap=gap)
        points, valid = depth_to_points(depth, K)
        for pose in (cam2base, None):
            masks, _ = segment_objects(points, valid, rng=0, cam2base=pose)
            on_plate = [m for m in masks if (m & (ids == 5)).sum() > 0.5 * m.sum()]
            assert len(on_plate) == int(found), (gap, pose is None)


def test_a_leaning_pose_needs_its_foot_below_the_given_height():
    from geosuction.scene import Plane, _floor_pose

    # A board 15 degrees off plumb, square to the back wall (z = 0.75), its foot at up = -0.1.
    t = np.radians(15.0)
    s, h = np.meshgrid(np.linspace(0, 0.15, 40), np.linspace(0.5, 0.7, 40))
    board = np.stack([-0.1 + s.ravel() * np.sin(t), 0.1 - s.ravel() * np.cos(t), h.ravel()], -1)
    up = np.array([0.0, -1.0, 0.0])
    wall = Plane(np.array([0.0, 0.0, -1.0]), 0.75, 1.0, 0.0, 100)
    assert _floor_pose(board, up, wall, plumb=True) == "leaning"
    assert _floor_pose(board, up, wall, plumb=True, below_m=-0.09) == "leaning"
    assert _floor_pose(board, up, wall, plumb=True, below_m=-0.11) is None
    assert _floor_pose(board, up, wall, plumb=False) is None  # plumb unknown


def test_up_from_a_pitched_cameras_roll_is_made_square_to_the_back_wall():
    # The outline's roll gives up in the image plane, gravity's only for a level camera. A
    # camera pitched down by 20 degrees sees the plumb back wall tilted by as much: up lies
    # in the wall's plane, and the rolled image up made square to the wall's normal is it.
    from geosuction.scene import Plane as ScenePlane
    from geosuction.scene import _plumb_up, _rolled_up

    for pitch, roll in ((20.0, 0.0), (10.0, 8.0), (0.0, -5.0)):
        # world: y down, the wall's normal -z; the camera pitched down, then rolled
        R = rotation_matrix((0, 0, 1), np.radians(roll)) @ rotation_matrix(
            (1, 0, 0), np.radians(pitch))
        true_up = R @ np.array([0.0, -1.0, 0.0])
        wall = ScenePlane(R @ np.array([0.0, 0.0, -1.0]), 0.75, 1.0, 0.0, 100)
        up = _plumb_up(_rolled_up(roll), wall)
        assert np.degrees(np.arccos(min(1.0, float(up @ true_up)))) < 0.5, (pitch, roll)
        assert abs(float(up @ wall.normal)) < 1e-9
        if pitch:  # the image's up alone is off by the pitch
            off = np.degrees(np.arccos(min(1.0, float(_rolled_up(roll) @ true_up))))
            assert off > pitch - 0.5


def test_a_standing_pose_faces_the_camera_upright_and_tall():
    # A box's face before the back wall, facing the camera as the wall does and plumb, stands
    # on the unseen floor; the shelf's front rail faces the camera too but is a strip a few
    # cm tall; a face 20 degrees off plumb, or with plumb unknown, is not standing.
    from geosuction.scene import Plane as ScenePlane
    from geosuction.scene import _floor_pose

    up = np.array([0.0, -1.0, 0.0])
    wall = ScenePlane(np.array([0.0, 0.0, -1.0]), 0.75, 1.0, 0.0, 100)

    def face(height, tilt_deg=0.0):
        x, y = np.meshgrid(np.linspace(-0.06, 0.06, 30), np.linspace(0.1 - height, 0.1, 30))
        t = np.radians(tilt_deg)  # about the x axis: the face leans back
        z = 0.6 + (y - 0.1) * np.tan(t)
        return np.stack([x.ravel(), y.ravel(), z.ravel()], -1)

    assert _floor_pose(face(0.14), up, wall, plumb=True) == "standing"
    assert _floor_pose(face(0.04), up, wall, plumb=True) is None  # a rail
    assert _floor_pose(face(0.14, 20.0), up, wall, plumb=True) is None
    assert _floor_pose(face(0.14), up, wall, plumb=False) is None
    assert _floor_pose(face(0.14), up, wall, plumb=True, below_m=-0.12) is None  # held up


def test_a_frame_around_the_back_wall_surrounds_it_a_face_before_it_does_not():
    from geosuction.scene import _surrounds

    wall = np.zeros((60, 80), bool)
    wall[10:50, 15:65] = True
    frame = np.zeros_like(wall)
    frame[5:55, 8:14] = frame[5:55, 66:72] = frame[5:10, 8:72] = True  # a U around it
    face = np.zeros_like(wall)
    face[25:50, 30:50] = True  # hides the wall behind it
    assert _surrounds(frame, wall)
    assert not _surrounds(face, wall & ~face)


def test_a_back_wall_reaches_down_to_the_lowest_point_seen():
    # A box standing before the wall hides the wall's foot: the visible wall ends above the
    # box's centroid. Reaching down to the lowest point seen, the bin's extent covers it.
    from geosuction.scene import Plane as ScenePlane
    from geosuction.scene import _over_support, _support_hull

    wall = ScenePlane(np.array([0.0, 0.0, -1.0]), 0.75, 1.0, 0.0, 100)
    x, y = np.meshgrid(np.linspace(-0.15, 0.15, 40), np.linspace(-0.2, -0.05, 20))
    points = np.stack([x, y, np.full_like(x, 0.75)], -1).astype(np.float32)
    floor = np.ones(x.shape, bool)
    centroid = np.array([0.0, 0.05, 0.6])  # y down: below the visible wall
    up = np.array([0.0, -1.0, 0.0])
    assert not _over_support(centroid, wall, _support_hull(points, floor, wall))
    hull = _support_hull(points, floor, wall, down_to=(up, -0.12))  # lowest seen: y = 0.12
    assert _over_support(centroid, wall, hull)
    beside = np.array([0.3, 0.05, 0.6])  # beside the bin: still outside
    assert not _over_support(beside, wall, hull)


def test_a_back_walls_outline_gives_the_cameras_roll():
    # The wall's region, seen through the shelf's frame, has straight edges square to
    # gravity; the image rotated about the principal point rotates them. A region without
    # straight edges gives none.
    from geosuction.scene import _outline_roll

    depth, ids, _ = open_shelf(K, lean_deg=15.0)
    for roll in (0.0, 10.0, -12.0):
        M = cv2.getRotationMatrix2D((K.cx, K.cy), roll, 1.0)
        wall = cv2.warpAffine((ids == 0).astype(np.uint8), M, (K.width, K.height),
                              flags=cv2.INTER_NEAREST) > 0
        assert abs(_outline_roll(wall) + roll) < 1.0  # image axes: y down
    disk = np.hypot(*np.mgrid[-90:90, -120:120]) < 60
    assert _outline_roll(disk) is None


@pytest.mark.realdata
@pytest.mark.skipif(not realdata_files(), reason=REALDATA_REASON)
def test_real_shelf_views_rolled_give_no_segment_off_the_objects():
    # A camera rolled about its optical axis (the depth and masks rotated about the principal
    # point): the leaning rule takes plumb from the back wall's outline, not the image's axes,
    # so the side walls never become "leaning" objects. Rolled by 15 degrees, a book in the
    # next bin shows past the right side wall: behind that wall, it is not in this bin.
    shelves = [p for p in realdata_files() if p.stem.startswith("apc2016_shelf_")]
    if not shelves:
        pytest.skip("no apc2016_shelf_* frames among the real frames")
    for path in shelves:
        frame = read_real_frame(path.stem)
        K_real = frame.intrinsics
        for roll in (10.0, -10.0, 15.0):
            M = cv2.getRotationMatrix2D((K_real.cx, K_real.cy), roll, 1.0)
            size = (K_real.width, K_real.height)
            depth = cv2.warpAffine(frame.depth_m, M, size, flags=cv2.INTER_NEAREST)
            truth = cv2.warpAffine(frame.masks.any(axis=0).astype(np.uint8), M, size,
                                   flags=cv2.INTER_NEAREST) > 0
            points, valid = depth_to_points(depth, K_real)
            masks, _ = segment_objects(points, valid, rng=0)
            for m in masks:
                assert (m & truth).sum() > 0.5 * m.sum(), (path.stem, roll)


def test_before_a_back_wall_a_slab_lying_on_the_unseen_floor_is_an_object():
    # Its top faces up (the base frame's +z, from the camera pose; without one the image's
    # up, within 20 degrees): lying on the floor that gives no depth, 20 cm before the wall,
    # with no foot seen.
    depth, ids, cam2base = open_shelf(K, pitch_deg=12.0, slab_y=0.14)
    points, valid = depth_to_points(depth, K)
    masks, plane = segment_objects(points, valid, rng=0, cam2base=cam2base)
    assert plane is not None and abs(plane.offset_m - 0.75) < 2e-3
    slab = ids == 5
    assert masks.shape[0] == 1
    assert (masks[0] & slab).sum() / (masks[0] | slab).sum() > 0.75


def test_an_object_joined_to_a_rim_cut_off_by_the_view_by_a_neck_is_cut_free():
    # A box on the floor joined to a bin's rim, which runs out of the view, by a bar of the
    # same height: one piece, cut off by the view's edge, dropped whole. Joined by a neck
    # (a 12-14 mm bar: a few pixels once its edges' depth steps are cut) the box is cut
    # free and found, with no pixel of the rim; joined broadly (16 mm and more) it is not.
    for width, found in ((0.012, True), (0.014, True), (0.016, False), (0.04, False)):
        prims = [Plane((0, 0, -1.0), 0.7), Box((0.0, -0.17, 0.66), (0.6, 0.08, 0.08)),
                 Box((0.0, -0.05, 0.66), (0.08, 0.08, 0.08)),
                 Box((0.0, -0.11, 0.66), (width, 0.06, 0.08))]
        depth, ids = render(prims, K)
        depth = depth + np.random.default_rng(3).normal(0.0, 0.0003, depth.shape)
        points, valid = depth_to_points(depth.astype(np.float32), K)
        masks, _ = segment_objects(points, valid, rng=0)
        assert masks.shape[0] == int(found), width
        if found:
            assert (masks[0] & (ids == 2)).sum() / (ids == 2).sum() > 0.95
            assert not (masks[0] & (ids == 1)).any()  # no rim


def test_a_cap_on_a_body_without_depth_stands_on_the_floor():
    # A clear bottle: its body gives no depth (a hole in the view reaching the table), its cap
    # does, 12 cm above the table with no foot seen: the foot is hidden in the hole, an
    # object. When the hole runs out of the view (no return beyond it, as past a table's
    # edge) it hides nothing: the cap is dropped.
    prims = [Plane((0, 0, -1.0), 0.7), Cylinder((0.03, 0.02, 0.64), 0.035, 0.12),
             Cylinder((0.03, 0.02, 0.575), 0.015, 0.01)]
    depth, ids = render(prims, K)
    depth = depth + np.random.default_rng(3).normal(0.0, 0.0003, depth.shape)
    for open_hole, n in ((False, 1), (True, 0)):
        hole = ids == 1
        if open_hole:
            hole[np.flatnonzero(hole.any(axis=1))[0]:, 150:153] = True
        points, valid = depth_to_points(np.where(hole, 0.0, depth).astype(np.float32), K)
        masks, _ = segment_objects(points, valid, rng=0)
        assert masks.shape[0] == n
        if n:
            assert (masks[0] & (ids == 2)).sum() / (masks[0] | (ids == 2)).sum() > 0.8


@pytest.mark.realdata
@pytest.mark.skipif(not realdata_files(), reason=REALDATA_REASON)
def test_real_frames_fingertip_veils_dropped_and_floor_refit_stable():
    # The PrimeSense single-object frames: the robot fingers at the image's bottom edge are
    # cut off, and the flying pixels between a fingertip and the table were two more
    # segments per frame; the veil rule leaves the one object. A PhoXi bin: the refitted
    # floor is the same plane for every seed (RANSAC's band alone moved it by 1 cm).
    from geosuction import read_frame

    files = {p.stem: p for p in realdata_files()}
    singles = sorted(k for k in files if k.startswith("gqcnn_primesense_single_"))
    if not singles or "gqcnn_phoxi_dexnet4_2" not in files:
        pytest.skip("the PrimeSense single and PhoXi frames are not among the real frames")
    for name in singles:
        f = read_frame(files[name])
        points, valid = depth_to_points(f.depth_m, f.intrinsics)
        masks, _ = segment_objects(points, valid, rng=0)
        assert masks.shape[0] == 1, name
        assert (masks[0] & f.masks[0]).sum() > 0.8 * masks[0].sum(), name
    f = read_frame(files["gqcnn_phoxi_dexnet4_2"])
    points, valid = depth_to_points(f.depth_m, f.intrinsics)
    offsets = [segment_objects(points, valid, rng=seed)[1].offset_m for seed in range(4)]
    assert max(offsets) - min(offsets) < 0.001


def test_a_table_in_a_room_is_the_support_not_the_floor_beyond_it():
    # Seen from above at 35 degrees, the room's floor has least behind it and is the largest
    # plane (63 % of the view), but it lies 0.5 m below the table, parallel to it, seen around
    # it: the floor beyond a raised support. The table is the support, its boxes the objects.
    depth, ids = table_in_room(K)
    assert (ids == 0).mean() > 0.5 and (ids == 1).mean() > 0.2
    points, valid = depth_to_points(depth, K)
    masks, plane = segment_objects(points, valid, rng=0)
    assert plane is not None and abs(plane.offset_m - 0.5) < 5e-3  # the table's top
    assert masks.shape[0] == 2
    for box in (ids == 2, ids == 3):
        assert max((m & box).sum() / (m | box).sum() for m in masks) > 0.9


def _tunnel_points(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(100, 100, 3) points: four walls of a tunnel (x = -+0.12, y = -+0.1; 20, 16, 13 and
    11 % of the points), its back wall (z = 1.0, 9 %) and scattered points in the corners
    beyond the walls (31 %): each wall has 15 % of the view behind it, the back wall none.
    Returns the points, the valid mask and the back wall's pixels."""
    n = 10000
    counts = {"x-": 2000, "x+": 1600, "y-": 1300, "y+": 1100, "back": 900}
    out = []
    for name, c in counts.items():
        u, z = rng.uniform(-0.09, 0.09, c), rng.uniform(0.5, 0.95, c)
        if name == "back":
            out.append(np.stack([rng.uniform(-0.1, 0.1, c), rng.uniform(-0.08, 0.08, c),
                                 np.ones(c)], -1))
        elif name[0] == "x":
            out.append(np.stack([np.full(c, 0.12 if name == "x+" else -0.12), u, z], -1))
        else:
            out.append(np.stack([u * 1.2, np.full(c, 0.1 if name == "y+" else -0.1), z], -1))
    c = n - sum(counts.values())
    sx, sy = rng.choice([-1.0, 1.0], c), rng.choice([-1.0, 1.0], c)
    out.append(np.stack([sx * rng.uniform(0.16, 0.3, c), sy * rng.uniform(0.13, 0.3, c),
                         rng.uniform(0.5, 0.95, c)], -1))
    points = np.concatenate(out).reshape(100, 100, 3).astype(np.float32)
    back = np.zeros(n, bool)
    start = sum(v for k, v in counts.items() if k != "back")
    back[start:start + counts["back"]] = True
    return points, np.ones((100, 100), bool), back.reshape(100, 100)


def test_when_every_large_plane_has_much_behind_it_smaller_planes_are_tried():
    # The floor has (almost) nothing behind it. A shelf bin seen at a yaw shows its side
    # walls, a leaning book and the top plate first, each with 7-10 % of the view behind
    # it; its back wall comes fifth with 9-12 %. Then up to two more planes of at least
    # 5 % are peeled, and the back wall, with nothing behind it, is the support.
    from geosuction.scene import _find_floor

    points, ok, back = _tunnel_points(np.random.default_rng(4))
    for seed in range(3):
        plane = _find_floor(points, ok, np.random.default_rng(seed))
        assert plane is not None and abs(plane.normal[2]) > 0.999, seed
        assert abs(plane.offset_m - 1.0) < 1e-3
        four_only = _find_floor(points, ok, np.random.default_rng(seed), more_planes=0)
        assert four_only is not None and abs(four_only.normal[2]) < 0.01  # a wall
    # Enough behind the walls' best is needed: with the corners gone, the largest wall
    # (nothing behind it either) stays the support, as before.
    near = np.linalg.norm(points[..., :2], axis=-1) < 0.16
    plane = _find_floor(points, near, np.random.default_rng(0))
    assert plane is not None and abs(plane.normal[0]) > 0.999 and plane.offset_m > 0.1


def test_a_side_wall_bounds_the_bin_a_plumb_plane_through_it_does_not():
    # Before a back wall (z = 0.75, seen between x = -0.13 and 0.13), the side walls are
    # the plumb planes square to it with the whole back wall on the camera's side. A box's
    # side face, plumb and square too (x = 0.02), has half the back wall beyond it.
    from geosuction.scene import Plane as ScenePlane
    from geosuction.scene import _side_walls

    rng = np.random.default_rng(0)
    h, w = 60, 100
    pts = np.zeros((h, w, 3), np.float32)
    region = np.zeros((h, w), bool)
    region[:, :40] = True  # the back wall
    pts[:, :40] = np.stack([rng.uniform(-0.13, 0.13, (h, 40)),
                            rng.uniform(-0.1, 0.1, (h, 40)), np.full((h, 40), 0.75)], -1)
    for x, cols in ((0.13, slice(40, 70)), (0.02, slice(70, 100))):  # wall, box side
        pts[:, cols] = np.stack([np.full((h, 30), x), rng.uniform(-0.1, 0.1, (h, 30)),
                                 rng.uniform(0.55, 0.74, (h, 30))], -1)
    ok, above = np.ones((h, w), bool), ~region
    back = ScenePlane(np.array([0.0, 0.0, -1.0]), 0.75, 1.0, 0.0, int(region.sum()))
    thr = np.full((h, w), 0.003, np.float32)
    up = np.array([0.0, -1.0, 0.0])
    walls, on = _side_walls(pts, ok, back, region, thr, above, up, 0.04,
                            np.random.default_rng(1))
    assert [round(abs(float(wl.offset_m)), 2) for wl in walls] == [0.13]
    assert on[:, 40:70].mean() > 0.99 and not on[:, 70:].any()
    # Without the wall, the box's side alone: no wall; without the bound test, it is one.
    no_wall = above.copy()
    no_wall[:, 40:70] = False
    walls, _ = _side_walls(pts, ok, back, region, thr, no_wall, up, 0.04,
                           np.random.default_rng(1))
    assert walls == ()
    walls, _ = _side_walls(pts, ok, back, region, thr, no_wall, up, 0.04,
                           np.random.default_rng(1), max_beyond=1.0)
    assert [round(abs(float(wl.offset_m)), 2) for wl in walls] == [0.02]


def test_a_side_wall_is_found_after_five_larger_planes():
    # Before a back wall the planes above it come largest first: the shelf's frame, the
    # top plate, books leaning on the walls, and then the side wall itself (held-out view
    # 6: the fifth plane, view 7: the eighth). Five larger planes that are no side wall
    # (three square to the back wall's normal, two leaning 12 and 20 degrees) come first.
    from geosuction.scene import Plane as ScenePlane
    from geosuction.scene import _side_walls

    rng = np.random.default_rng(0)
    h = 60
    u, v = rng.uniform(-0.1, 0.1, (2, h, 200))

    def plane(cols: int, point: tuple, e1: tuple, e2: tuple) -> np.ndarray:
        p0, a, b = (np.asarray(x, np.float64) for x in (point, e1, e2))
        return (p0 + u[:, :cols, None] * a + v[:, :cols, None] * b).astype(np.float32)

    def lean(deg: float) -> tuple:
        t = np.radians(deg)
        return (np.sin(t), np.cos(t), 0.0)

    parts = [plane(40, (0, 0, 0.75), (1, 0, 0), (0, 1, 0)),       # the back wall
             plane(24, (0, 0, 0.40), (1, 0, 0), (0, 1, 0)),       # the frame
             plane(22, (0, -0.1, 0.6), (1, 0, 0), (0, 0, 1)),     # the top plate
             plane(20, (-0.06, 0, 0.6), lean(20.0), (0, 0, 1)),   # a leaning book
             plane(18, (0, 0.09, 0.6), (1, 0, 0), (0, 0, 1)),     # a lip
             plane(16, (0.05, 0, 0.6), lean(12.0), (0, 0, 1)),    # another book
             plane(12, (0.13, 0, 0.65), (0, 0.7, 0), (0, 0, 1))]  # the side wall
    pts = np.concatenate(parts, axis=1)
    ok = np.ones(pts.shape[:2], bool)
    region = np.zeros_like(ok)
    region[:, :40] = True
    back = ScenePlane(np.array([0.0, 0.0, -1.0]), 0.75, 1.0, 0.0, int(region.sum()))
    thr = np.full(ok.shape, 0.003, np.float32)
    up = np.array([0.0, -1.0, 0.0])
    walls, on = _side_walls(pts, ok, back, region, thr, ~region, up, 0.04,
                            np.random.default_rng(1))
    assert [round(abs(float(wl.offset_m)), 2) for wl in walls] == [0.13]
    assert on[:, -12:].mean() > 0.99 and not on[:, :-12].any()
    walls, _ = _side_walls(pts, ok, back, region, thr, ~region, up, 0.04,
                           np.random.default_rng(1), tries=4)
    assert walls == ()


def test_one_side_wall_a_side_the_one_the_back_wall_reaches():
    # The back wall runs from x = -0.13 to 0.13. Of parallel planes on its left: a book
    # 1.7 cm before the wall (x = -0.113; the back wall runs on past it) and the wall; or
    # the wall and the next bin's wall a bin's width beyond (x = -0.41): the wall each time.
    from geosuction.scene import Plane as ScenePlane
    from geosuction.scene import _one_wall_a_side

    rng = np.random.default_rng(0)
    inner = np.stack([rng.uniform(-0.13, 0.13, 500), rng.uniform(-0.1, 0.1, 500),
                      np.full(500, 0.75)], -1)

    def left(x: float) -> ScenePlane:  # the plane x = -x, its normal toward the bin
        return ScenePlane(np.array([1.0, 0.0, 0.0]), x, 1.0, 0.0, 100)

    right = ScenePlane(np.array([-1.0, 0.0, 0.0]), 0.13, 1.0, 0.0, 100)
    assert _one_wall_a_side([left(0.113), left(0.13)], inner) == [1]
    assert _one_wall_a_side([left(0.13), left(0.41)], inner) == [0]
    assert _one_wall_a_side([left(0.41), right, left(0.13)], inner) == [1, 2]
    assert _one_wall_a_side([left(0.41)], inner) == [0]  # alone: kept (bounds the bin)


def test_a_piece_of_two_planes_meeting_in_a_valley_is_split_a_ridge_is_not():
    # Where depth is sparse the pixel-wise crease test finds no normals at the valley
    # between a book and a box lying against its foot; the piece is then two planes, each
    # before the other (seen from the camera), 90 degrees apart here: two pieces. A box's
    # two faces (a ridge: each behind the other's plane) stay one.
    from geosuction.scene import _split_valleys

    h, w = 60, 60
    v, u = np.mgrid[0:h, 0:w]
    x, y = (u - 29.5) * 0.004, (v - 29.5) * 0.004
    valley = np.stack([x, y, 0.66 - np.abs(x)], -1)  # the middle farthest
    ridge = np.stack([x, y, 0.60 + np.abs(x)], -1)  # the middle nearest
    noise = np.random.default_rng(0).normal(0.0, 0.0005, (h, 2 * w))
    points = np.concatenate([valley, ridge], axis=1).astype(np.float32)
    points[..., 2] += noise.astype(np.float32)
    labels = np.zeros((h, 2 * w), np.int32)
    labels[:, :w], labels[:, w:] = 1, 2
    boxes = np.array([[0, 0, 0, 0, 0], [0, 0, w, h, h * w], [w, 0, w, h, h * w]], np.int32)
    out, keep, out_boxes = _split_valleys(labels, [1, 2], boxes, points, 300.0, 40.0, 3e-3)
    assert sorted(keep) == [1, 2, 3]
    left, right = out[:, :w], out[:, w:]
    assert set(np.unique(left)) == {1, 3} and (right == 2).all()
    # each half of the valley is one piece, split at its bottom
    assert len(np.unique(left[:, :28])) == 1 and len(np.unique(left[:, 32:])) == 1
    assert np.unique(left[:, :28])[0] != np.unique(left[:, 32:])[0]
    for k in (1, 3):  # the boxes follow the pieces
        c, r, bw, bh, area = out_boxes[k]
        ys, xs = np.nonzero(out == k)
        assert (c, r, bw, bh, area) == (xs.min(), ys.min(), np.ptp(xs) + 1, np.ptp(ys) + 1,
                                        len(xs))
    # Planes 30 degrees apart are no crease of 40: not split.
    shallow = np.stack([x, y, 0.66 - np.abs(x) * np.tan(np.radians(15))], -1).astype(np.float32)
    out, keep, _ = _split_valleys(labels[:, :w], [1], boxes[:2], shallow, 300.0, 40.0, 3e-3)
    assert keep == [1] and (out == 1).all()
    # A step: a book's face (z = 0.7) running on 2.5 cm below the top of a box lying before
    # its foot (y = 0.05, z 0.55-0.68): the box's top lies before the book's plane, the
    # book behind the box's. Two pieces; as one ridge-free piece it had no pose.
    u2 = np.linspace(-0.1, 0.1, 30)
    book = np.stack(np.broadcast_arrays(u2[None, :], np.linspace(0.0, 0.15, h)[:, None], 0.7), -1)
    top = np.stack(np.broadcast_arrays(u2[None, :], 0.05, np.linspace(0.55, 0.68, h)[:, None]),
                   -1)
    step = np.concatenate([book, top], axis=1).astype(np.float32)
    out, keep, _ = _split_valleys(labels[:, :w], [1], boxes[:2], step, 300.0, 40.0, 3e-3)
    assert sorted(keep) == [1, 2]
    assert len(np.unique(out[:, :30])) == 1 and len(np.unique(out[:, 30:])) == 1
    assert out[0, 0] != out[0, -1]


def test_before_a_back_wall_what_lies_on_the_unseen_floor_is_judged_by_its_slant():
    # Seen from a level camera 10 cm above it, the floor before a back wall (no depth) is
    # seen at 80 degrees, and so is the top of a box lying on it: steeper than the 60
    # degree veil, but no veil. Other poses keep the support's (the back wall's) measure,
    # and so does a flat piece by a side wall (the cardboard foot of a divider).
    from geosuction.scene import Plane as ScenePlane
    from geosuction.scene import _seen_edge_on

    wall = ScenePlane(np.array([0.0, 0.0, -1.0]), 0.75, 1.0, 0.0, 100)
    up, centroid = np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.1, 0.6])
    m = np.zeros((20, 20), bool)
    m[5:15, 5:15] = True
    walls_far, walls_near = np.zeros_like(m), np.zeros_like(m)
    walls_near[:, 16:] = True  # 2 px from the piece
    steep, shallow = np.tan(np.radians(61.0)), np.tan(np.radians(55.0))
    assert _seen_edge_on(steep, centroid, wall, 60.0, None, up, m, None)
    assert not _seen_edge_on(steep, centroid, wall, 60.0, "lying", up, m, None)
    assert not _seen_edge_on(steep, centroid, wall, 60.0, "lying", up, m, walls_far)
    assert _seen_edge_on(steep, centroid, wall, 60.0, "lying", up, m, walls_near)
    assert not _seen_edge_on(steep, centroid, wall, 60.0, "leaning", up, m, walls_near)
    assert _seen_edge_on(steep, centroid, wall, 60.0, "standing", up, m, None)
    assert not _seen_edge_on(shallow, centroid, wall, 60.0, None, up, m, walls_near)
    # even lying, a piece seen beyond the floor's own slant plus 10 degrees is a veil
    assert _seen_edge_on(np.tan(np.radians(89.5)), centroid, wall, 60.0, "lying", up, m, None)
