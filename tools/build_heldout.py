"""Build held-out real frames: the frames of the same public repositories that
``../shared/realdata`` does not ship, in the same ``.npz`` layout.

The real-frame set holds 5 of the 15 views of the APC 2016 shelf scene, 10 of the
gqcnn examples and 2 of the 4 M2T2 real scenes. This writes the others, from local
clones of the three repositories, so the no-mask figures can be measured on frames
the segmenter was not built on (docs/evaluation.md, "Held-out frames")::

    git clone https://github.com/BerkeleyAutomation/gqcnn
    git clone https://github.com/NVlabs/M2T2
    git clone https://github.com/andyzeng/apc-vision-toolbox
    python -m tools.build_heldout --gqcnn gqcnn --m2t2 M2T2 \\
        --apc apc-vision-toolbox --out heldout/
    geosuction evaluate --no-masks heldout/*.npz

``--uoc`` adds the nine demo frames of NVlabs/UnseenObjectClustering (tabletop
scenes, three of them a table seen with the room's floor around it). They carry no
masks, so ``evaluate`` has nothing to judge on them; score them and look::

    git clone https://github.com/NVlabs/UnseenObjectClustering
    python -m tools.build_heldout --uoc UnseenObjectClustering --out heldout/
    geosuction score heldout/held_uoc_demo_*.npz --overlay uoc/

What each frame holds, as the real-frame set's README gives it:

- ``held_gqcnn_primesense_single_5..9``, ``held_gqcnn_primesense_clutter_2..4``:
  ``data/examples/{single_object,clutter}/primesense/``; PrimeSense intrinsics
  (``data/calib/primesense/primesense.intr``); ``masks``: the 8-connected components
  (at least 0.05 % of the image) of the one binary segmask, so touching objects are
  one mask.
- ``held_gqcnn_phoxi_fcgqcnn_0..4``: ``data/examples/clutter/phoxi/fcgqcnn/``; the
  colour (twice the depth's size) box-averaged to the depth grid; PhoXi intrinsics.
- ``held_m2t2_real_02``, ``_03``: ``sample_data/real_world/``; ``masks``: the instance
  ids of 100 and above in ``seg.png``; ``K`` and ``camera_pose`` from ``meta_data.pkl``.
- ``held_apc2016_shelf_5..14``: ``data/sample/scene-0000/``; the depth PNG decoded as
  its toolbox does (uint16 rotated right by 3 bits, 1/10000 m); ``masks``: one per
  nonzero value of ``segm/frame-*.segm.png``; ``K`` and ``camera_pose`` from
  ``cam.info.txt``. Views 5-9 look down by 10 degrees, 10-14 by 20 (the shipped
  views 0-4 are level).

- ``held_uoc_demo_0..8``: ``data/demo/00000*-{color,depth}.png`` (depth in mm, as its
  ``tools/test_images.py`` reads it) and ``data/demo/camera_params.json``; no masks.

``camera_pose`` is stored as an extra key (as in the real-frame set), not as the
frame's ``cam2base``: the scorer does not read it. The frames' licences are the
repositories' (research use); keep them out of any repository. Progress goes to
stderr, one line per frame; each file is written atomically.
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from geosuction import Frame, Intrinsics
from geosuction.io import write_frame

MIN_COMPONENT = 0.0005  # of the image: gqcnn's segmask components kept as masks


def _need(path: Path) -> Path:
    if not path.is_file():
        raise SystemExit(f"build_heldout: missing {path} (is the clone complete?)")
    return path


def _rgb(path: Path) -> np.ndarray:
    img = cv2.imread(str(_need(path)), cv2.IMREAD_COLOR)
    if img is None:
        raise SystemExit(f"build_heldout: cannot read {path} as an image")
    return np.ascontiguousarray(img[..., ::-1])


def _components(seg: np.ndarray) -> list[np.ndarray]:
    n, lab = cv2.connectedComponents(seg.astype(np.uint8), connectivity=8)
    return [lab == k for k in range(1, n) if (lab == k).sum() >= MIN_COMPONENT * seg.size]


def _save(out: Path, name: str, rgb: np.ndarray, depth: np.ndarray, K: Any,
          masks: list[np.ndarray] | None, meta: dict[str, Any],
          extra: dict[str, np.ndarray] | None = None) -> None:
    depth = np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)
    h, w = depth.shape
    if rgb.shape[:2] != (h, w):
        rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
    frame = Frame(rgb=rgb, depth_m=depth, intrinsics=Intrinsics.from_K(K, w, h),
                  masks=None if masks is None else
                  np.asarray(masks, dtype=bool).reshape(len(masks), h, w),
                  meta=dict(meta, name=name))
    write_frame(out / f"{name}.npz", frame, extra=extra)
    print(f"{name}: {w}x{h}, {'no' if masks is None else len(masks)} masks, "
          f"{np.mean(depth > 0):.0%} of the pixels with depth", file=sys.stderr)


def gqcnn(repo: Path, out: Path) -> None:
    """The gqcnn examples the real-frame set does not ship."""
    def intr(name: str) -> list[list[float]]:
        d = json.loads(_need(repo / f"data/calib/{name}/{name}.intr").read_text())
        return [[d["_fx"], 0.0, d["_cx"]], [0.0, d["_fy"], d["_cy"]], [0.0, 0.0, 1.0]]

    sets = [("single_object/primesense", range(5, 10), "primesense_single", "primesense",
             "PrimeSense Carmine"),
            ("clutter/primesense", range(2, 5), "primesense_clutter", "primesense",
             "PrimeSense Carmine"),
            ("clutter/phoxi/fcgqcnn", range(5), "phoxi_fcgqcnn", "phoxi", "Photoneo PhoXi S")]
    for sub, ids, stem, calib, camera in sets:
        K = intr(calib)
        for i in ids:
            base = repo / "data/examples" / sub
            depth = np.load(_need(base / f"depth_{i}.npy")).squeeze().astype(np.float32)
            seg = cv2.imread(str(_need(base / f"segmask_{i}.png")), cv2.IMREAD_GRAYSCALE) > 0
            _save(out, f"held_gqcnn_{stem}_{i}", _rgb(base / f"color_{i}.png"), depth, K,
                  _components(seg), {"source": "gqcnn", "camera": camera,
                                     "path": f"data/examples/{sub}/{i}"})


def m2t2(repo: Path, out: Path) -> None:
    """M2T2's real scenes 02 and 03 (00 and 01 are in the real-frame set)."""
    for i in ("02", "03"):
        base = repo / "sample_data/real_world" / i
        depth = np.load(_need(base / "depth.npy")).astype(np.float32)
        seg = cv2.imread(str(_need(base / "seg.png")), cv2.IMREAD_UNCHANGED)
        with open(_need(base / "meta_data.pkl"), "rb") as fh:
            meta = pickle.load(fh)  # the repository's own sample file
        ids = [int(v) for v in np.unique(seg) if v >= 100]
        _save(out, f"held_m2t2_real_{i}", _rgb(base / "rgb.png"), depth, meta["intrinsics"],
              [seg == v for v in ids],
              {"source": "m2t2", "camera": "m2t2_real", "mask_ids": ids,
               "object_label": meta.get("object_label")},
              extra={"camera_pose": np.asarray(meta["camera_pose"], dtype=np.float64)})


def apc(repo: Path, out: Path) -> None:
    """Views 5-14 of the APC 2016 shelf scene (0-4 are in the real-frame set)."""
    base = repo / "data/sample/scene-0000"
    info = _need(base / "cam.info.txt").read_text().splitlines()

    def block(title: str, rows: int) -> np.ndarray:
        at = next((n for n, line in enumerate(info) if line.strip() == title), None)
        if at is None:
            raise SystemExit(f"build_heldout: {base / 'cam.info.txt'} has no {title!r}")
        return np.array([[float(x) for x in info[at + 1 + r].split()] for r in range(rows)])

    K = block("# Color camera intrinsic matrix", 3)
    for i in range(5, 15):
        raw = cv2.imread(str(_need(base / f"frame-{i:06d}.depth.png")), cv2.IMREAD_UNCHANGED)
        v = raw.astype(np.uint32)
        depth = ((((v << 13) | (v >> 3)) & 0xFFFF) / 10000.0).astype(np.float32)
        segm = cv2.imread(str(_need(base / f"segm/frame-{i:06d}.segm.png")),
                          cv2.IMREAD_UNCHANGED)
        if segm.ndim == 3:
            segm = segm[..., 0]
        pose = block(f"# Camera-to-world extrinsic matrix (camera pose) for frame-{i:06d}", 4)
        _save(out, f"held_apc2016_shelf_{i}", _rgb(base / f"frame-{i:06d}.color.png"), depth,
              K, [segm == x for x in np.unique(segm) if x > 0],
              {"source": "apc_vision_toolbox", "camera": "Intel RealSense F200",
               "path": f"data/sample/scene-0000/frame-{i:06d}"},
              extra={"camera_pose": pose})


def uoc(repo: Path, out: Path) -> None:
    """The nine demo frames of UnseenObjectClustering (no masks)."""
    base = repo / "data/demo"
    cam = json.loads(_need(base / "camera_params.json").read_text())
    K = [[cam["fx"], 0.0, cam["x_offset"]], [0.0, cam["fy"], cam["y_offset"]], [0.0, 0.0, 1.0]]
    for i in range(9):
        raw = cv2.imread(str(_need(base / f"{i:06d}-depth.png")), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.dtype != np.uint16:
            raise SystemExit(f"build_heldout: {base / f'{i:06d}-depth.png'} is not a 16-bit PNG")
        _save(out, f"held_uoc_demo_{i}", _rgb(base / f"{i:06d}-color.png"),
              raw.astype(np.float32) / 1000.0, K, None,
              {"source": "UnseenObjectClustering", "path": f"data/demo/{i:06d}",
               "licence": "NVIDIA Source Code License (non-commercial research)"})


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gqcnn", type=Path, help="a clone of BerkeleyAutomation/gqcnn")
    ap.add_argument("--m2t2", type=Path, help="a clone of NVlabs/M2T2")
    ap.add_argument("--apc", type=Path, help="a clone of andyzeng/apc-vision-toolbox")
    ap.add_argument("--uoc", type=Path, help="a clone of NVlabs/UnseenObjectClustering")
    ap.add_argument("--out", type=Path, required=True, help="directory for the .npz files")
    args = ap.parse_args(argv)
    if not (args.gqcnn or args.m2t2 or args.apc or args.uoc):
        ap.error("give at least one of --gqcnn, --m2t2, --apc, --uoc")
    args.out.mkdir(parents=True, exist_ok=True)
    for fn, repo in ((gqcnn, args.gqcnn), (m2t2, args.m2t2), (apc, args.apc),
                     (uoc, args.uoc)):
        if repo is not None:
            if not repo.is_dir():
                ap.error(f"{repo} is not a directory")
            fn(repo, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
