"""The product's version: the extension manifest's ``version`` (blender_manifest.toml, the one place it is
written; pyproject.toml's is checked against it by tests/test_cli.py)."""

from __future__ import annotations

import tomllib
from pathlib import Path

MANIFEST = Path(__file__).resolve().parents[1] / "blender_manifest.toml"

__version__: str = tomllib.loads(MANIFEST.read_text(encoding="utf-8"))["version"]
