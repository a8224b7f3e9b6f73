"""Rewrite the scene-key table in README.md from multiscale.scene.SCHEMA."""
from pathlib import Path

from multiscale.scene import markdown_table

readme = Path(__file__).resolve().parent.parent / "README.md"
text = readme.read_text()
start = text.index("| key | unit | default |")
end = text.find("\n\n", start)
end = len(text) if end < 0 else end
readme.write_text(text[:start] + markdown_table() + text[end:])
