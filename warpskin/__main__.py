"""``python -m warpskin`` runs the command line."""

from .cli import entry

entry()
