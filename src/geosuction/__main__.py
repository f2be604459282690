"""``python -m geosuction`` runs the command line."""

from .cli import main

main()
