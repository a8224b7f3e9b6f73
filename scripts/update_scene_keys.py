"""Write docs/scene-keys.md from multiscale.scene.SCHEMA (the scene-key reference)."""
from pathlib import Path

from multiscale.scene import scene_keys_document

target = Path(__file__).resolve().parent.parent / "docs" / "scene-keys.md"
target.write_text(scene_keys_document())
print(f"wrote {target}")
