"""Draw docs/img/segmentation_tote.png: offline segmentation in a tote, and a workspace.

An analytic tote (floor 0.70 m below a top-down camera, four walls flaring
outward by 20 degrees) holds two touching boxes of different heights with a
ball against the taller one, a box tilted 30 degrees (seen on two faces) and a
12 mm slab; one more box stands near the tote's edge. Four panels, 0.4 mm
depth noise, seed 5:

1. the depth;
2. the 0.1 rule (one support plane, every component above it, no walls,
   nothing about the view's edge): the walls come back as "objects";
3. :func:`geosuction.scene.segment_objects` now: floor and walls are support,
   the touching objects are split at the depth steps, the box on two faces
   stays one object (a convex edge is not a cut);
4. the same with a workspace (a pixel ROI, drawn): the box outside it is
   not looked at.

It also draws docs/img/segmentation_shelf.png: a shelf bin seen from the front
through its frame, the floor under the box without depth (polished metal) and
the back wall seen only above it (the box is found though its centroid lies
beyond the wall's visible extent; a panel on the wall is its relief); and a clear bottle whose body gives no depth
while its cap does (the cap is found: its foot is hidden in the body's hole). Each
object's title gives its unseen share (:func:`geosuction.scene.unseen_fractions`): above 0.5
the scorer gives it no confident grasp.

And docs/img/segmentation_unseen_floor.png: the floor before a back wall gives no depth
(:func:`tools.analytic.open_shelf`). A book leaning 15 degrees on a side wall is found, with
plumb from the camera pose or, without one, from the back wall's outline, and so is one
leaning 8 degrees (the side walls are support: it is cut from its wall); standing plumb
it is not told from the wall; a slab lying flat on the floor is found.

And docs/img/segmentation_table_room.png: a table 0.5 m high in a room, seen from above
at 35 degrees with the floor all around it (:func:`tools.analytic.table_in_room`). The
floor is the largest plane and has nothing behind it; taken for the support, the table is
one piece cut off by the view and the boxes on it stand on it: nothing is found. It is the
room's floor beyond a raised support (``scene.RAISED_M``): the table is the support.

    python -m tools.plot_segmentation          # from the checkout root (needs the sim extra: matplotlib)
"""

from pathlib import Path

import numpy as np

from geosuction import Intrinsics, depth_to_points
from geosuction.scene import segment_objects, support_plane_from_points, unseen_fractions
from geosuction.workspace import Workspace
from tools import analytic
from tools.analytic import Box, Cylinder, Plane, Sphere, make_frame, render, rotation_matrix

OUT = Path(__file__).resolve().parents[1] / "docs" / "img" / "segmentation_tote.png"
OUT_SHELF = OUT.with_name("segmentation_shelf.png")
OUT_FLOOR = OUT.with_name("segmentation_unseen_floor.png")
OUT_TABLE = OUT.with_name("segmentation_table_room.png")


def scene() -> list:
    t = np.tan(np.radians(20.0))
    floor_z = 0.70
    walls = [Plane((1.0, 0.0, t), -(0.2 + floor_z * t)), Plane((-1.0, 0.0, t), -(0.2 + floor_z * t)),
             Plane((0.0, 1.0, t), -(0.14 + floor_z * t)), Plane((0.0, -1.0, t), -(0.14 + floor_z * t))]
    return [
        Plane((0.0, 0.0, -1.0), floor_z),
        Box((-0.09, -0.04, floor_z - 0.04), (0.08, 0.07, 0.08)),   # two touching boxes,
        Box((-0.01, -0.04, floor_z - 0.06), (0.08, 0.07, 0.12)),   # the second taller
        Box((0.09, 0.05, floor_z - 0.035), (0.07, 0.08, 0.07),
            rotation_matrix((1, 0, 0), np.radians(30))),            # seen on two faces
        Sphere((0.065, -0.04, floor_z - 0.035), 0.035),             # touching the tall box
        Box((-0.07, 0.07, floor_z - 0.006), (0.09, 0.06, 0.012)),  # a flat slab, 12 mm
        Box((0.175, -0.03, floor_z - 0.03), (0.04, 0.05, 0.06)),   # by the tote's edge
        *walls,
    ]


def colour(masks: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    rng = np.random.default_rng(3)
    img = np.full(shape + (3,), 0.15)
    for m in masks:
        img[m] = rng.uniform(0.35, 1.0, 3)
    return img


def main() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    K = Intrinsics(fx=380.0, fy=380.0, cx=199.5, cy=149.5, width=400, height=300)
    frame = make_frame(scene(), K, object_ids=[1, 2, 3, 4, 5, 6], noise_m=0.0004, rng=5)
    points, valid = depth_to_points(frame.depth_m, K)
    old, _ = segment_objects(points, valid, rng=0, max_walls=0, crease_deg=180.0,
                             keep_cut_off=True, jump_m=0.01, jump_rel=0.02,
                             min_height_m=0.006, noise_k=0.0)
    new, _ = segment_objects(points, valid, rng=0)
    roi = (0, 0, 300, 300)
    inside, _ = segment_objects(points, valid, rng=0, workspace=Workspace(roi_px=roi))
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.6), constrained_layout=True)
    axes[0].imshow(np.where(valid, frame.depth_m, np.nan), cmap="viridis")
    axes[0].set_title("depth (0.4 mm noise)")
    axes[1].imshow(colour(old, frame.shape))
    axes[1].set_title(f"0.1 rule: one plane, every component: {old.shape[0]}")
    axes[2].imshow(colour(new, frame.shape))
    axes[2].set_title(f"now: floor + walls are support: {new.shape[0]} objects")
    axes[3].imshow(colour(inside, frame.shape))
    axes[3].add_patch(Rectangle((roi[0] - 0.5, roi[1] - 0.5), roi[2] - roi[0], roi[3] - roi[1],
                                fill=False, edgecolor="white", linestyle="--", linewidth=1.5))
    axes[3].set_title(f"workspace roi_px={roi}: {inside.shape[0]} objects")
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    OUT.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT, dpi=80)
    print(f"wrote {OUT}: 0.1 rule {old.shape[0]}, now {new.shape[0]}, "
          f"in the workspace {inside.shape[0]} (truth: {frame.masks.shape[0]} objects)")


def shelf_and_bottle(plt) -> None:
    """docs/img/segmentation_shelf.png (module docstring): depth and objects for each scene."""
    K = Intrinsics(fx=300.0, fy=300.0, cx=119.5, cy=89.5, width=240, height=180)
    shelf = [Plane((0, 0, -1.0), 0.75), Plane((0, -1.0, 0), 0.08),         # wall, metal floor
             Box((0.0, 0.04, 0.6), (0.3, 0.08, 0.08)),                     # the box on it
             Box((0.04, -0.06, 0.7425), (0.06, 0.04, 0.015)),              # a panel on the wall
             Box((0.0, -0.13, 0.35), (0.5, 0.14, 0.04)), Box((0.0, 0.13, 0.35), (0.5, 0.14, 0.04)),
             Box((-0.12, 0.0, 0.35), (0.1, 0.4, 0.04)), Box((0.12, 0.0, 0.35), (0.1, 0.4, 0.04))]
    bottle = [Plane((0, 0, -1.0), 0.7), Cylinder((0.03, 0.02, 0.64), 0.035, 0.12),
              Cylinder((0.03, 0.02, 0.575), 0.015, 0.01)]                    # table, body, cap
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.4), constrained_layout=True)
    for (prims, dark, name), pair in zip(((shelf, 1, "shelf"), (bottle, 1, "bottle")),
                                         (axes[:2], axes[2:])):
        depth, ids = render(prims, K)
        noise = np.random.default_rng(7).normal(0.0, 0.0004, depth.shape)
        depth = np.where(ids == dark, 0.0, depth + noise).astype(np.float32)
        points, valid = depth_to_points(depth, K)
        masks, _ = segment_objects(points, valid, rng=0)
        unseen = unseen_fractions(masks, valid)
        pair[0].imshow(np.where(valid, depth, np.nan), cmap="viridis")
        pair[0].set_title(f"{name}: depth (white: none)")
        pair[1].imshow(colour(masks, depth.shape))
        shares = ", ".join(f"{u:.2f}" for u in unseen)
        pair[1].set_title(f"{name}: {masks.shape[0]} object{'s' * (masks.shape[0] != 1)}, "
                          f"unseen share {shares}")
        print(f"{name}: {masks.shape[0]} objects, unseen share {shares}")
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.savefig(OUT_SHELF, dpi=80)
    print(f"wrote {OUT_SHELF}")


def unseen_floor(plt) -> None:
    """docs/img/segmentation_unseen_floor.png (module docstring)."""
    K = Intrinsics(fx=300.0, fy=300.0, cx=119.5, cy=89.5, width=240, height=180)
    cases = [("book leaning 15 deg, plumb from the outline", dict(lean_deg=15.0), False),
             ("book leaning 15 deg, with pose", dict(lean_deg=15.0), True),
             ("book leaning 8 deg, plumb from the outline", dict(lean_deg=8.0), False),
             ("book standing plumb, with pose", dict(lean_deg=0.0), True),
             ("slab lying flat, with pose", dict(pitch_deg=12.0, slab_y=0.14), True)]
    fig, axes = plt.subplots(1, 6, figsize=(24, 3.4), constrained_layout=True)
    for ax, (name, kw, with_pose) in zip(axes[1:], cases):
        depth, ids, cam2base = analytic.open_shelf(K, **kw)
        points, valid = depth_to_points(depth, K)
        masks, _ = segment_objects(points, valid, rng=0, cam2base=cam2base if with_pose else None)
        img = colour(masks, depth.shape)
        img[(ids == 5) & ~masks.any(axis=0)] = (0.55, 0.1, 0.1)  # the object, not found
        ax.imshow(img)
        ax.set_title(f"{name}: {masks.shape[0]} object{'s' * (masks.shape[0] != 1)}")
        print(f"{name}: {masks.shape[0]} objects")
        if kw.get("lean_deg") == 15.0 and not with_pose:  # the depth panel
            axes[0].imshow(np.where(valid, depth, np.nan), cmap="viridis")
            axes[0].set_title("leaning book: depth (white: none)")
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.savefig(OUT_FLOOR, dpi=80)
    print(f"wrote {OUT_FLOOR} (dark red: the book or slab where it is not found)")


def table_room(plt) -> None:
    """docs/img/segmentation_table_room.png (module docstring)."""
    K = Intrinsics(fx=300.0, fy=300.0, cx=119.5, cy=89.5, width=240, height=180)
    depth, ids = analytic.table_in_room(K)
    points, valid = depth_to_points(depth, K)
    floor = support_plane_from_points(points, ids == 0, rng=0)
    on_floor, _ = segment_objects(points, valid, rng=0, plane=floor)
    now, plane = segment_objects(points, valid, rng=0)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4), constrained_layout=True)
    axes[0].imshow(np.where(valid, depth, np.nan), cmap="viridis")
    axes[0].set_title("table in a room: depth")
    for ax, masks, name in ((axes[1], on_floor, "the room's floor as support"),
                            (axes[2], now, "now: the table is the support")):
        img = colour(masks, depth.shape)
        img[(ids >= 2) & ~masks.any(axis=0)] = (0.55, 0.1, 0.1)  # a box, not found
        ax.imshow(img)
        ax.set_title(f"{name}: {masks.shape[0]} object{'s' * (masks.shape[0] != 1)}")
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.savefig(OUT_TABLE, dpi=80)
    print(f"wrote {OUT_TABLE}: on the floor {on_floor.shape[0]} objects, now {now.shape[0]} "
          f"(support {plane.offset_m if plane else float('nan'):.2f} m from the camera; "
          "dark red: a box not found)")


if __name__ == "__main__":
    import argparse

    # No options: --help says what is drawn (and where) before anything is written.
    argparse.ArgumentParser(description=__doc__.split("\n\n")[0]).parse_args()
    main()
    import matplotlib.pyplot as plt

    shelf_and_bottle(plt)
    unseen_floor(plt)
    table_room(plt)
