"""The scenes shipped inside the package, so that the commands' defaults work from any folder.

Both are the paper's Fig. 5 cuboid on the table in front of HIRO: alone (``target_only``), and
with one obstacle beside it (``example``).
"""

from __future__ import annotations

from pathlib import Path

SCENES = Path(__file__).parent / "scenes"
EXAMPLE_SCENE = SCENES / "example.json"
TARGET_ONLY_SCENE = SCENES / "target_only.json"
