"""Optional adapters at the edges: one module per extra.

Nothing here is imported by ``import geosuction``. Each module raises an
``ImportError`` naming the extra to install when its dependency is missing.
"""
