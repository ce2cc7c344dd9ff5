"""Simplify: the hi-poly decimated to the lo-poly budget and measured against it (``decimate``)."""
