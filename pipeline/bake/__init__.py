"""Bake: normal and height maps from the hi-poly onto the lo-poly's UV layout (``maps``), over the
exact UV rasteriser of ``texels``."""
