"""lopoly pipeline: hi-poly meshes in, render-ready lo-poly USD assets out."""

__version__ = "0.1.0"
