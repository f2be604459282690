"""Harnesses beside the package, not in it (not installed; run from a source checkout).

- :mod:`tools.analytic`: analytic scenes ray-cast to exact depth (the tests'
  known answers, the benchmarks' scenes, the shipped example frame);
- :mod:`tools.fuzz`: random-frame fuzzing of the scorer,
  ``python -m tools.fuzz --frames 10000 --method all --seed 0``;
- :mod:`tools.make_example_frame`: regenerates ``examples/data/boxes_on_plane.npz``.

Each runs as ``python -m tools.<name>`` from the checkout root (``-m`` puts the
working directory on ``sys.path``); the tests and benchmarks import them the
same way (``pythonpath = ["."]`` in ``pyproject.toml``'s pytest section).
"""
