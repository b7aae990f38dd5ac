"""Developer scripts: the Blender session helper, sample blends, demo, renders, packaging; not in the zip."""
