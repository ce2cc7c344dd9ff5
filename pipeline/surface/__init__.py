"""Surface of the lo-poly: crease-split corner normals (``normals``), UV charts (``uv``, xatlas),
MikkTSpace tangents (``tangents``)."""
