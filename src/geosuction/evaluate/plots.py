"""PNG plots of the experiment results (matplotlib, Agg backend; written atomically)."""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from .experiments.common import ExperimentResult

__all__ = ["plot_clutter", "plot_clutter_example", "plot_consistency", "plot_field_examples", "plot_grasp",
           "plot_levels", "plot_result", "result_from_json"]

_COLORS = {"knn": "#1f77b4", "sobel": "#ff7f0e", "ransac": "#2ca02c"}


def _pyplot():
    try:
        import matplotlib
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("plots need matplotlib: pip install 'geosuction[sim]'") from exc
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str | os.PathLike) -> Path:
    from ..io import write_bytes

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return write_bytes(path, buf.getvalue())


def _interval(d: dict) -> tuple[float, float, float]:
    if not d["n"]:
        return np.nan, 0.0, 0.0
    r = d["rate"]
    lo, hi = d["ci95"]
    return r, r - lo, hi - r


def plot_grasp(result: ExperimentResult, path: str | os.PathLike) -> Path:
    """Success rate per level, parameter set and method with Wilson 95 % intervals.

    Bars: the simulator, one per (preset, method), presets told apart by
    hatching; hollow markers: the paper's robot (paper suite only).
    """
    plt = _pyplot()
    meta = result.meta
    methods, labels = meta["methods"], meta["presets"]
    levels = [r["level"] for r in result.rows]
    x = np.arange(len(levels))
    cols = [(label, m) for m in methods for label in labels]
    width = 0.8 / len(cols)
    hatches = ["", "//", "..", "xx"]
    fig, ax = plt.subplots(figsize=(7 + 1.5 * (len(labels) - 1), 4))
    for k, (label, m) in enumerate(cols):
        vals = np.array([_interval(r["sim"][label][m]) for r in result.rows])
        xs = x - 0.4 + width * (k + 0.5)
        ax.bar(xs, vals[:, 0], width * 0.9, color=_COLORS.get(m), alpha=0.75,
               hatch=hatches[labels.index(label) % len(hatches)], edgecolor="k", linewidth=0.3,
               label=f"{m}, {label} preset")
        ax.errorbar(xs, vals[:, 0], yerr=vals[:, 1:].T, fmt="none", ecolor="k", capsize=3, lw=1)
        if "robot" in result.rows[0] and label == labels[-1]:
            pap = np.array([_interval(r["robot"][m]) for r in result.rows])
            xr = xs + width * 0.35
            ax.errorbar(xr, pap[:, 0], yerr=pap[:, 1:].T, fmt="o", mfc="none", mec=_COLORS.get(m),
                        ecolor=_COLORS.get(m), capsize=2, lw=0.8, label=f"{m} (paper, robot)")
    ax.set_xticks(x, [f"Level {lv}" if lv != "all" else "All" for lv in levels])
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("grasp success (Wilson 95% CI)")
    ax.set_title(f"Single-object grasp success — synthetic, suite={meta.get('suite', 'paper')}, "
                 f"detection={meta['detection']}")
    ax.legend(fontsize=7, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.1))
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, path)


def plot_consistency(result: ExperimentResult, path: str | os.PathLike) -> Path:
    """Per-trial 3-D SD of the selected point per method and level (box plots), paper means as stars."""
    plt = _pyplot()
    methods = result.meta["methods"]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6))
    ax = axes[0]
    pos, data, cols = [], [], []
    for li, lv in enumerate((1, 2, 3)):
        for k, m in enumerate(methods):
            sd = [r["sd_mm"] for r in result.records if r["level"] == lv and r["method"] == m
                  and r["sd_mm"] is not None]
            p = li * (len(methods) + 1) + k
            pos.append(p)
            data.append(np.maximum(sd, 0.1) if sd else [np.nan])  # log axis: floor at 0.1 mm
            cols.append(_COLORS.get(m))
            row = next(r for r in result.rows if r["level"] == lv and r["method"] == m)
            ax.plot(p, row["paper_sd_mm"], "*", color=cols[-1], mec="k", ms=10, zorder=5)
    bp = ax.boxplot(data, positions=pos, widths=0.7, patch_artist=True, showfliers=True)
    for patch, c in zip(bp["boxes"], cols):
        patch.set_facecolor(c)
        patch.set_alpha(0.6)
    centers = [li * (len(methods) + 1) + (len(methods) - 1) / 2 for li in range(3)]
    ax.set_xticks(centers, ["Level 1", "Level 2", "Level 3"])
    ax.set_ylabel("3-D SD of the selected point per trial (mm)")
    ax.set_title("Point spread per trial (boxes: sim; stars: paper means)", fontsize=9)
    ax.set_yscale("log")
    ax.set_ylim(bottom=0.1)
    handles = [plt.Rectangle((0, 0), 1, 1, color=_COLORS.get(m), alpha=0.6) for m in methods]
    ax.legend(handles, methods, fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    ax = axes[1]
    for k, m in enumerate(methods):
        rows = [r for r in result.rows if r["method"] == m]
        xs = np.arange(len(rows)) + (k - 1) * 0.25
        ax.errorbar(xs, [r["time_ms_mean"] or np.nan for r in rows], yerr=[r["time_ms_sd"] or 0 for r in rows],
                    fmt="o", color=_COLORS.get(m), capsize=3, label=f"{m} (sim)")
        ax.errorbar(xs + 0.08, [r["paper_time_ms_mean"] for r in rows], yerr=[r["paper_time_ms_sd"] for r in rows],
                    fmt="s", mfc="none", color=_COLORS.get(m), capsize=2, lw=0.8, label=f"{m} (paper)")
    ax.set_xticks(range(4), ["Level 1", "Level 2", "Level 3", "All"])
    ax.set_yscale("log")
    ax.set_ylabel("scoring time per frame (ms)")
    ax.set_title("Scoring time per frame (sim: this machine; paper: their PC)", fontsize=9)
    ax.legend(fontsize=7, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.08))
    ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"Consistency — synthetic, detection={result.meta['detection']}, "
                 f"{result.meta['frames']} frames per trial")
    fig.tight_layout()
    return _save(fig, path)


def plot_clutter(result: ExperimentResult, path: str | os.PathLike) -> Path:
    """Recall, conditional success and retrieval per density group, paper values as hollow markers."""
    plt = _pyplot()
    keys = [("detection_recall", "paper_recall_pct", "Det. recall"),
            ("conditional_success", "paper_conditional_pct", "Grasp/Det."),
            ("retrieval", "paper_retrieval_pct", "E2E retrieval")]
    groups = [r["group"] for r in result.rows]
    x = np.arange(len(groups))
    fig, ax = plt.subplots(figsize=(7, 4))
    for k, (key, pkey, label) in enumerate(keys):
        vals = np.array([_interval(r[key]) for r in result.rows])
        xs = x - 0.3 + 0.3 * k
        c = f"C{k}"
        ax.bar(xs, vals[:, 0], 0.27, color=c, alpha=0.75, label=f"{label} (sim)")
        ax.errorbar(xs, vals[:, 0], yerr=vals[:, 1:].T, fmt="none", ecolor="k", capsize=3, lw=1)
        ax.plot(xs, [r[pkey] / 100 for r in result.rows], "o", mfc="none", mec=c, ms=8, mew=1.5,
                label=f"{label} (paper)")
    ax.set_xticks(x, [f"{g} cartons" if g != "all" else "All" for g in groups])
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("rate (Wilson 95% CI)")
    ax.set_title(f"Clutter — synthetic, {result.meta['method']}, detection={result.meta['detection']}")
    ax.legend(fontsize=7, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.1))
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, path)


def result_from_json(path: str | os.PathLike) -> ExperimentResult:
    """An :class:`ExperimentResult` read back from the ``.json`` the CLI wrote (to re-plot it)."""
    import json

    data = json.loads(Path(path).read_text())
    for row in data["rows"]:
        if isinstance(row.get("level"), str) and row["level"].isdigit():
            row["level"] = int(row["level"])
    if data["name"] == "grasp" and data["rows"] and "sim" not in data["rows"][0]:
        _upgrade_grasp(data)
    return ExperimentResult(data["name"], data["rows"], data["records"], data["meta"])


def _upgrade_grasp(data: dict) -> None:
    """Grasp JSON written before the presets (rows ``<method>``, ``paper_<method>``) in today's shape."""
    methods = data["meta"]["methods"]
    data["meta"].setdefault("presets", ["default"])
    data["meta"].setdefault("suite", "paper")
    for row in data["rows"]:
        row["sim"] = {"default": {m: row.pop(m) for m in methods}}
        row["robot"] = {m: row.pop(f"paper_{m}") for m in methods}
        row["failures"] = {"default": {m: row.pop(f"failures_{m}", {}) for m in methods}}
        recs = [r for r in data["records"] if row["level"] == "all" or r["level"] == row["level"]]
        row["fallbacks"] = {"default": {m: sum(bool(r.get("fallback")) for r in recs if r["method"] == m)
                                        for m in methods}}


def plot_result(result: ExperimentResult, path: str | os.PathLike) -> Path:
    """The plot for ``result.name``."""
    return {"consistency": plot_consistency, "grasp": plot_grasp, "clutter": plot_clutter}[result.name](result, path)


def plot_levels(path: str | os.PathLike, *, per_level: int = 4, seed: int = 0) -> Path:
    """A figure like the paper's Fig. 3: synthetic cartons at deformation levels 1-3.

    Each carton is rendered alone on the belt (RGB, and the noisy depth below
    it), cropped around its ground-truth mask.
    """
    from ..synth import render_scene, single_carton_scene

    plt = _pyplot()
    fig, axes = plt.subplots(6, per_level, figsize=(2.2 * per_level, 9.5))
    for li, lv in enumerate((1, 2, 3)):
        for k in range(per_level):
            scene = single_carton_scene(lv, camera_height_m=0.7, rng=np.random.default_rng([seed, lv, k]))
            frame, truth = render_scene(scene, rng=np.random.default_rng([seed, lv, k, 1]))
            ys, xs = np.nonzero(truth["instance"] == 0)
            r0, r1 = max(ys.min() - 10, 0), min(ys.max() + 10, frame.shape[0])
            c0, c1 = max(xs.min() - 10, 0), min(xs.max() + 10, frame.shape[1])
            spec = scene.objects[0].spec
            ax = axes[2 * li, k]
            ax.imshow(frame.rgb[r0:r1, c0:c1])
            ax.set_title(f"L{lv} {spec.kind} {spec.volume_ml:.0f} ml", fontsize=8)
            d = frame.depth_m[r0:r1, c0:c1].astype(float)
            d[d <= 0] = np.nan
            ax = axes[2 * li + 1, k]
            ax.imshow(d, cmap="viridis_r")
            ax.set_title("depth (holes white)", fontsize=7)
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle("Synthetic cartons: level 1 (undeformed), 2 (mild), 3 (crushed)")
    fig.tight_layout()
    return _save(fig, path)


def plot_clutter_example(path: str | os.PathLike, *, n_cartons: int = 7, n_distractors: int = 4,
                         method: str = "sobel", seed: int = 5) -> Path:
    """One dense synthetic scene like the paper's Fig. 4: masks, score map, grasps and verdicts.

    Left: RGB with the cartons' ground-truth mask outlines and each selected
    grasp (green: the judge says sealed and held; red: failed, with the
    reason). Right: the noisy depth with the footprint-averaged score map.
    """
    import cv2

    from ..pipeline import score_frame
    from ..synth import compose_scene, render_scene
    from ..synth.raycast import MeshRaycaster
    from .experiments.judging import judge_grasp

    plt = _pyplot()
    rng = np.random.default_rng(seed)
    scene = compose_scene(n_cartons, n_distractors, spread=0.8, max_overlap=0.1, rng=rng)
    frame, truth = render_scene(scene, rng=rng)
    result = score_frame(frame, method=method, rng=0)
    caster = MeshRaycaster(scene.meshes())
    rgb = frame.rgb.copy()
    for mask in frame.masks:
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(rgb, contours, -1, (255, 255, 255), 1)
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.2))
    axes[0].imshow(rgb)
    for obj, j in zip(result.objects, truth["mask_object"]):
        verdict = judge_grasp(scene, caster, obj.grasp, int(j))
        if obj.grasp is None:
            continue
        u, v = obj.grasp.pixel_uv
        ok = verdict["success"]
        axes[0].plot(u, v, "o", ms=7, mfc="lime" if ok else "red", mec="k")
        if not ok:
            axes[0].annotate(verdict["failure"], (u, v), xytext=(6, -6), textcoords="offset points",
                             fontsize=7, color="red", weight="bold")
    axes[0].set_title(f"{len(frame.masks)} cartons + {n_distractors} distractors: "
                      f"{method} grasps (green = seal and hold)", fontsize=9)
    d = frame.depth_m.astype(float)
    d[d <= 0] = np.nan
    axes[1].imshow(d, cmap="gray_r")
    sm = axes[1].imshow(result.score_map, cmap="turbo", vmin=0, vmax=1, alpha=0.85)
    fig.colorbar(sm, ax=axes[1], fraction=0.03, label="footprint-averaged score")
    axes[1].set_title("noisy depth (D455-like) and score map", fontsize=9)
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.tight_layout()
    return _save(fig, path)


def plot_field_examples(path: str | os.PathLike, *, n: int = 4, method: str = "sobel", seed: int = 0,
                        level: int = 1) -> Path:
    """Field-suite frames: the erroneous mask, each preset's score map and pick, and the judge's verdict.

    Row 1: RGB around the target with its true mask (white) and the mask the
    scorer got (yellow), and the picks of the ``paper`` (circle) and
    ``default`` (square) presets, green when the judge says sealed and held,
    red otherwise. Rows 2-3: each preset's footprint-averaged score map.
    """
    import cv2

    from ..params import preset
    from ..pipeline import score_frame
    from ..synth import field_scene, noisy_frame, random_mask_error, render_clean
    from ..synth.raycast import MeshRaycaster
    from .experiments.judging import judge_grasp

    plt = _pyplot()
    fig, axes = plt.subplots(3, n, figsize=(3.6 * n, 8.4), squeeze=False)
    for k in range(n):
        rng = np.random.default_rng([seed, level, k])
        scene = field_scene(level, rng=rng)
        frame, truth = noisy_frame(scene, render_clean(scene), carton_masks=False, rng=rng)
        mask, info = random_mask_error(truth["instance"] == 0, truth["instance"], 0, rng=rng)
        caster = MeshRaycaster(scene.meshes())
        ys, xs = np.nonzero(truth["instance"] == 0)
        r0, r1 = max(ys.min() - 30, 0), min(ys.max() + 30, frame.shape[0])
        c0, c1 = max(xs.min() - 30, 0), min(xs.max() + 30, frame.shape[1])
        rgb = frame.rgb.copy()
        for m, colour in ((truth["instance"] == 0, (255, 255, 255)), (mask, (255, 220, 0))):
            contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            cv2.drawContours(rgb, contours, -1, colour, 2)
        axes[0, k].imshow(rgb[r0:r1, c0:c1])
        for row, (label, marker) in enumerate((("paper", "o"), ("default", "s")), start=1):
            res = score_frame(frame.with_masks(mask[None], ("carton",)), preset(label), method=method, rng=0)
            g = res.objects[0].grasp
            axes[row, k].imshow(res.score_map[r0:r1, c0:c1], cmap="turbo", vmin=0, vmax=1)
            if g is None:
                continue
            verdict = judge_grasp(scene, caster, g, 0)
            u, v = g.pixel_uv
            colour = "lime" if verdict["success"] else "red"
            for ax in (axes[0, k], axes[row, k]):
                ax.plot(u - c0, v - r0, marker, ms=9, mfc=colour, mec="k")
            fb = ", fallback" if g.fallback else ""
            axes[row, k].set_title(f"{label}: score {g.score:.2f}{fb}\n{verdict['failure'] or 'sealed, held'}",
                                   fontsize=8)
        m = scene.meta
        err = info["kind"] + (f" {info['px']} px" if info["px"] else "")
        axes[0, k].set_title(f"{m['support']}, tilt {m['camera_tilt_deg']:.0f} deg, "
                             f"{m['camera_distance_m']:.2f} m\nmask: {err} (IoU {info['iou']:.2f})", fontsize=8)
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(f"Field suite, level {level}, {method}: true mask white, scored mask yellow; "
                 "o = paper preset, square = default preset (green: seals and holds)", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)
