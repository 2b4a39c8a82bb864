"""Fixtures of the tile tests; the helpers live in ``tileserver.py`` beside this file."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from tileserver import tile_folder, tile_server

__all__ = ["tile_folder", "tile_server"]
