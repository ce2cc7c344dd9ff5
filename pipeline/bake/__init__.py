"""Bake: the hi-poly's bake scene and the normal and height maps baked from it onto the lo-poly's UV
layout (``maps``: the ``hi_scene`` and ``bake`` stages), over the exact UV rasteriser of ``texels``;
the maps read at the same hits (``surface_maps``: base colour, ambient occlusion, bent normals,
thickness, curvature)."""
