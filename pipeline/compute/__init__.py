"""What the stages run on: compiled kernels (``kernels``, numba; ``surface_kernels``: texture
sampling and hemisphere rays), the process-wide thread pool
(``parallel``), Embree ray and closest-point queries on the hi-poly (``queries``, ``point_query``),
Morton codes (``morton``) and the workers' malloc settings (``allocator``). Imports no stage."""
