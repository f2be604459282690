"""The ``sim`` extra's gate: importing this module without open3d raises ``ImportError``.

``geosuction.synth`` imports it first, so the simulator is importable only with
``pip install 'geosuction[sim]'``. It checks that open3d is installed
(``importlib.util.find_spec``) without importing it: open3d loads when
something is rendered (:func:`geosuction.synth.raycast.require_open3d`).
"""

import importlib.util

if importlib.util.find_spec("open3d") is None:
    raise ImportError(
        "geosuction.synth (the carton simulator) needs the 'sim' extra, and open3d is not "
        "installed: pip install 'geosuction[sim]'"
    )
