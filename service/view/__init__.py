"""The plan page's files (package data beside this module), served under `/view`."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

VIEW_DIR = Path(str(resources.files(__name__)))
ASSETS = {"view.js": "text/javascript", "view.css": "text/css"}
"""The page's own files and their media types."""
