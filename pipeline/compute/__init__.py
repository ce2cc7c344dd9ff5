"""What the stages run on: compiled kernels (``kernels``, numba; ``surface_kernels``: texture
sampling and hemisphere rays), the process-wide thread pool
(``parallel``), Embree ray and closest-point queries on the hi-poly (``queries``, ``point_query``),
Morton codes (``morton``), the workers' malloc settings (``allocator``) and the running stage's
fractional progress (``stage_progress``). Imports no stage."""
