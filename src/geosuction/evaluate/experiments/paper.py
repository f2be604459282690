"""The paper's own robot numbers (Tables I-III), printed beside the simulated ones."""

from __future__ import annotations

__all__ = ["PAPER_CLUTTER_COUNTS", "PAPER_TABLE_I", "PAPER_TABLE_II", "PAPER_TABLE_III"]

#: Table I of the paper: level -> method -> (N trials, SD mm, time ms mean, time ms sd).
PAPER_TABLE_I = {
    1: {"knn": (20, 7.0, 237, 50), "sobel": (20, 11.9, 127, 6), "ransac": (20, 4.5, 5610, 3157)},
    2: {"knn": (30, 12.4, 266, 65), "sobel": (30, 17.1, 135, 7), "ransac": (30, 12.2, 6105, 3423)},
    3: {"knn": (34, 9.2, 212, 27), "sobel": (34, 11.9, 137, 10), "ransac": (34, 9.8, 2116, 876)},
    "all": {"knn": (84, 9.9, 239, 55), "sobel": (84, 13.8, 134, 9), "ransac": (84, 9.4, 4477, 3249)},
}
#: Table II of the paper: level -> method -> (successes, attempts).
PAPER_TABLE_II = {
    1: {"knn": (30, 30), "sobel": (30, 30), "ransac": (30, 30)},
    2: {"knn": (26, 30), "sobel": (27, 30), "ransac": (26, 30)},
    3: {"knn": (23, 33), "sobel": (25, 33), "ransac": (26, 33)},
    "all": {"knn": (79, 93), "sobel": (82, 93), "ransac": (82, 93)},
}
#: Table III of the paper: group -> (scenes, recall %, grasp/det %, E2E %); all: 175 cartons,
#: 146 detected, 127 grasped.
PAPER_TABLE_III = {
    "2-4": (15, 86.7, 92.3, 80.0),
    "5-8": (20, 82.3, 85.0, 70.0),
    "all": (35, 83.4, 87.0, 72.6),
}
PAPER_CLUTTER_COUNTS = {"present": 175, "detected": 146, "grasped": 127}
