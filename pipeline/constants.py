"""Every tolerance and convention of the pipeline, each with the reason for its value."""
from __future__ import annotations

# --- Space ---------------------------------------------------------------
# USD output is right-handed, Y up. Inputs with Z up are rotated once at load.
OUTPUT_UP_AXIS = "Y"

# --- Input ---------------------------------------------------------------
# The mesh formats an input file may have (pipeline/mesh/load.py reads them).
SUPPORTED_SUFFIXES = (".obj", ".ply", ".off", ".stl", ".gltf", ".glb")

# --- Hygiene -------------------------------------------------------------
# Vertices closer than this fraction of the bbox diagonal are welded: scans and
# CAD exports carry duplicated seam vertices that are identical up to float noise.
WELD_TOLERANCE_REL = 1e-7
# A face with area below (this * diagonal)^2 is zero-area; quadric collapse in
# pymeshlab segfaults on such faces, so they are removed before decimation.
ZERO_AREA_REL = 1e-12
# Inputs above this triangle count are refused before loading the rest of the
# pipeline, so a corrupt or absurd file cannot exhaust memory. Set above the largest input
# known to load (lopoly.bench.inputs.bumpy_sphere(10), 20,971,520 triangles); what decides on a
# given machine is the memory estimate below.
MAX_INPUT_TRIANGLES = 25_000_000
# Memory estimate of load_mesh (mesh.load_memory_estimate): peak resident bytes per input
# triangle and a fixed part (interpreter, numpy/scipy/numba/trimesh imports, compiled kernels).
# Both are upper bounds of the peak RSS of loading binary PLY inputs in a fresh process (rounded
# up from the largest per-triangle figure seen), so the estimate errs towards refusing. An input
# whose estimate exceeds the memory available (/proc/meminfo MemAvailable) is refused before it
# is read.
LOAD_BYTES_PER_TRIANGLE = 200
LOAD_BYTES_FIXED = 256 << 20

# --- Normals -------------------------------------------------------------
# Below this squared length an accumulated normal is considered cancelled
# (opposite faces) and the face normal is used instead of dividing by ~0.
NORMAL_EPS_SQ = 1e-24
# The hi-poly's corner normals take a vertex's whole fan as one group without walking it when each
# face normal's cosine to the vertex normal exceeds cos(crease / 2) by this: far above the dots'
# rounding (a few ulps), so any two such faces are within the crease angle (bake.maps).
FAN_CONE_MARGIN = 1e-12
# Faces per block of the hi-poly's face normals and angles (bake.maps.face_normals_angles): the
# corners' atan2 terms of one block stay in cache for numpy's arctan2 instead of a whole-mesh array.
FACE_TERMS_BLOCK = 1 << 15
# Two corner normals a file gives at one vertex are the same (the edge between their faces smooth)
# above this cosine: about 0.08 degrees, above the rounding of normals written with 4-6 decimals.
AUTHORED_NORMAL_COSINE = 1.0 - 1e-6

# --- UVs -----------------------------------------------------------------
# xatlas can take minutes on pathological inputs; the lo-poly mesh we unwrap is
# bounded so that the chart search always terminates in reasonable time.
MAX_UV_TRIANGLES = 400_000
XATLAS_MAX_ITERATIONS = 1
# xatlas packs charts on a grid this many times coarser than the map (surface.uv.UVOptions.pack_scale):
# its packer's cost grows with the grid's texels, and gutters stay at least the padding in map texels.
UV_PACK_SCALE = 2
# ... but never on a grid coarser than this many texels (smaller maps pack on their own grid),
UV_PACK_MIN_RESOLUTION = 256
# ... and only layouts of at least this many triangles: there the packer's cost is the unwrap's
# largest part, while a small layout packs fast on the map's grid and its few large charts can lose
# texel density to the coarse grid's rounding (the figures are in the commit that set this).
UV_PACK_COARSE_MIN_TRIANGLES = 4000

# --- Decimation ----------------------------------------------------------
# Max-error mode searches the face budget; it stops after this many trials.
MAX_ERROR_SEARCH_STEPS = 8
# ... or when the smallest passing budget is within this factor of the largest failing one.
MAX_ERROR_BUDGET_TOLERANCE = 1.10
# First budget tried in max-error mode (the power-law model then predicts the next).
MAX_ERROR_FIRST_GUESS = 2000
# Inputs above this are first simplified once to max(n/4, this) so search trials start smaller.
MAX_ERROR_CASCADE_FACES = 40_000
# Quadric collapse runs on a copy centred on its bbox and scaled to exactly this bbox diagonal.
# MeshLab's collapse (vcglib TriEdgeCollapseQuadric) weights each face plane by its area, so a
# vertex quadric grows as length^6; its priority is rescaled by 1e8 / diagonal^6, but the guard
# that decides whether to use the quadric's optimal position compares the *raw* quadric with an
# absolute QuadricEpsilon of 1e-15. Near unit size that guard fails for most collapses of a
# dense mesh, which then land on edge midpoints (the scale dependence of decimation quality).
# At a diagonal of 1024 the raw quadrics of a 20M-triangle scan are still far above 1e-15 and far
# below float64 trouble, and a fixed diagonal (not a power of two near the input's) makes the
# result the same whatever the input's units, up to rounding.
QUADRIC_DIAGONAL = 1024.0
# ... and with its coordinates rounded to this grid (about 1e-9 of that diagonal, far below any
# decimation error). A shape given in other units differs from the unit-size copy by rounding
# (1 ulp); the collapse breaks its many equal-priority ties on flat CAD regions by such bits, so
# without the grid the same part collapsed differently in other units.
QUADRIC_GRID = 2.0 ** -20
# Cascade: inputs larger than max(CASCADE_RATIO x the budget, CASCADE_MIN_FACES) are first simplified by meshoptimizer
# (almeshopt.simplify: quadric error, vertices kept in place, linear-time, releases the GIL) to
# that size, and the quadric collapse (optimal placement) finishes from there.
CASCADE_RATIO = 4
# ... but never to fewer than this many faces: below it the collapse alone is fast, and from an
# intermediate this fine its result matches the collapse of the whole input.
CASCADE_MIN_FACES = 100_000
# Inputs of at most this many faces are first decimated with fast-simplification (Forstmann's
# quadric simplifier, with optimal placement and no quality penalty) on the normalised copy; larger
# ones go through the cascade alone (meshoptimizer, then the quadric collapse).
FORSTMANN_MAX_FACES = 64_000_000
# Forstmann's simplifier holds the GIL and runs on one core, in time linear in its input: above
# this many faces it first simplifies FORSTMANN_SLAB_FACES-sized slabs along the longest axis
# (their cuts locked, so the slabs still share every cut vertex), in child processes at once,
# each to its share of an intermediate of max(FORSTMANN_SLAB_INTERMEDIATE, CASCADE_RATIO x the
# budget) faces; the welded intermediate is then simplified to the budget as a whole. The number
# of slabs depends on the input alone, never on the cores, so the result is the same anywhere.
FORSTMANN_SLAB_MIN_FACES = 1_000_000
FORSTMANN_SLAB_FACES = 4_000_000
FORSTMANN_SLAB_INTERMEDIATE = 200_000
# Its aggressiveness (the growth of its per-pass error threshold): the library's default.
FORSTMANN_AGGRESSIVENESS = 7.0
# Its thresholds are absolute, so it runs on a copy of a fixed bbox diagonal (snapped to
# QUADRIC_GRID): the first of these whose result is within the budget (the larger, the finer its
# passes; on small coarse meshes its pass limit can stop it above the budget there).
FORSTMANN_DIAGONALS = (16384.0, 1024.0)
# ... and these on a planar surface (FORSTMANN_MAX_COPLANAR): its many collapses of (nearly) zero
# error are then taken in finer passes, in the order of their error, rather than all in one; on
# curved scans the finest diagonal stops above the budget, so they keep FORSTMANN_DIAGONALS.
FORSTMANN_FLAT_DIAGONALS = (65536.0,) + FORSTMANN_DIAGONALS
# A surface with at least this fraction of its interior edges between coplanar faces (normals
# within COPLANAR_COSINE_GAP of each other: CAD flats) has collapses that cost nothing, which
# the quadric collapse's planar term finds and Forstmann's passes do not: the collapse runs too.
FORSTMANN_MAX_COPLANAR = 0.25
# Coplanar means a dihedral angle below ~0.008 degrees: the float noise of CAD flats stays below
# it, while neighbouring faces of a dense smooth scan bend by more (a sphere of 20M faces: 0.06).
COPLANAR_COSINE_GAP = 1e-8
# ... measured on a fixed-seed random subset of the faces, as many as keep about this many interior
# edges with both faces (a subset of k of n faces keeps ~1.5 n (k / n)^2 of them: k = sqrt(pairs n / 1.5),
# 19k of a 52k scan, 190k of 5.2M). 10k pairs put the estimate within ~0.005 (one standard error) of
# the whole mesh's: far enough from FORSTMANN_MAX_COPLANAR for scans (at most 0.03) and CAD (0.39 up).
COPLANAR_SAMPLE_PAIRS = 10_000
# Its lo-poly is kept when the input is not planar (above), it is within the budget, keeps a
# watertight input watertight, has no flipped face, and its Hausdorff max is at most this many
# times its mean: a max far above the
# mean is error concentrated in a few places (a thin CAD fin collapsed, a torn part), and then the
# quadric collapse runs too and the better of the two (fewer flips, then lower max) is kept.
FORSTMANN_MAX_OVER_MEAN = 50.0
# Every decimated lo-poly's vertices are then refitted to the hi-poly (simplify/refit.py): each moves
# to the least-squares point of the hi-poly's face planes nearest its faces, from at most this many
# hi-poly faces (a fixed-seed random subset of larger inputs, each weighted by its area over the
# fraction kept) ...
REFIT_SAMPLES = 1_000_000
# ... with a pull towards its own position of this fraction of the planes' weight (the trace of its
# quadric), which keeps a vertex where its planes do not pin it (along a flat, a crease) and bounds
# how far it moves. One pass; the decimation's measure then judges the result.
REFIT_REGULARISATION = 0.01
# A lo face the refit turns by more than this (or collapses) has its vertices put back, in up to
# this many passes (then the refit is dropped): the move never folds a face over.
REFIT_MAX_TURN_DEG = 60.0
# ... and no vertex moves farther than this share of its shortest edge.
REFIT_MAX_MOVE = 0.25
REFIT_UNFOLD_PASSES = 4
# meshoptimizer splits an input of at least this many faces into FAST_SPLIT_PARTS slabs simplified
# at once (below it a single call is quick, and the locked cuts would take a larger share of the
# intermediate). A fixed count, not the core count: the same input gives the same lo-poly anywhere.
FAST_SPLIT_MIN_FACES = 1_000_000
FAST_SPLIT_PARTS = 2
# Hausdorff sampling: this many area-weighted points on each surface, plus its vertices (an even
# stride of them beyond this count); distances are exact closest points through Embree. The cost
# is linear in this count; the sampled max converges slowly (it is one point's distance), but far
# faster than the gap between a good lo-poly and a broken one (WARN_* below). `lopoly bench
# decimate` compares tools with its own, denser sampling.
HAUSDORFF_SAMPLES = 50_000
# A decimation whose own metrics show it broken is built with status "warning" (and fails the
# build under --strict): more than this fraction of its faces facing away from the hi-poly ...
WARN_FLIPPED_FRACTION = 0.01
# A lo face counts as flipped when its normal is more than 120 degrees from the normal of the hi face
# at its centroid's closest hi-poly point (cosine below this). Faces at about 90 degrees are no
# flips: the rim faces of a hand-made carrier box, whose closest hi-poly point is on the relief above.
FLIPPED_COSINE = -0.5
# ... or a symmetric Hausdorff max above this fraction of the hi-poly's bbox diagonal: a coarse
# sphere halved is coarse, as asked, not broken, and stays below it; torn parts and shards go past it.
WARN_HAUSDORFF_MAX = 0.05

# --- LOD chains ----------------------------------------------------------
# A LOD k > 0 simplified from LOD0's render mesh (sharing LOD0's UVs and maps) may stop above its
# target where LOD0's chart corners cannot move. When it keeps more than this times its target
# triangle count it is rebuilt on its own (stage lods): LOD0's geometry decimated to the target,
# with its own normals, xatlas UVs, tangents and baked maps (manifest lods[k].uv_layout "own").
LOD_OWN_LAYOUT_TOLERANCE = 1.25
# A coarse LOD of a watertight LOD0 that meshoptimizer left open (an edge of four faces) is made
# again stopped a little earlier, up to this many times (simplify.lods.closed_lod).
LOD_CLOSED_TRIES = 6

# --- USD -----------------------------------------------------------------
# The root layer is binary crate: smaller and faster to open than usda, and the
# format engines' importers are tested against most.
USD_LAYER_FORMAT = "usdc"
# Prim layout under the defaultPrim /<Asset> (a component-kind Xform).
USD_MESH_PRIM = "Mesh"
USD_MATERIALS_SCOPE = "Materials"
USD_LOD_VARIANT_SET = "LOD"  # the root prim's variant set of a LOD chain (variants LOD0, LOD1, ...)
USD_LOD_SCREEN_SIZE = "lodScreenSize"  # lopoly:lodScreenSize on each LOD's Mesh
USD_GEOMETRY_SUFFIX = "_geometry"  # setting usd_payload: OUT/<asset>/<asset>_geometry.usd holds the geometry
USD_MATERIAL_PRIM = "Material"
# A LOD with its own UV layout (LOD_OWN_LAYOUT_TOLERANCE) has its own Material beside it in the
# Materials scope, named this plus "LOD<k>" (Material_LOD2), bound only to that LOD's Mesh.
USD_LOD_MATERIAL_PREFIX = "Material_"
USD_SURFACE_SHADER = "PreviewSurface"
USD_ST_READER = "StReader"
USD_NORMAL_TEXTURE = "NormalTexture"
USD_HEIGHT_TEXTURE = "HeightTexture"
# Authored but wired to nothing: a renderer that wants object-space normals finds it by name.
USD_OBJECT_NORMAL_TEXTURE = "ObjectNormalTexture"
USD_BASE_COLOR_TEXTURE = "BaseColorTexture"  # UsdUVTexture -> PreviewSurface.inputs:diffuseColor
USD_OCCLUSION_TEXTURE = "OcclusionTexture"  # UsdUVTexture .r -> PreviewSurface.inputs:occlusion
USD_BENT_NORMAL_TEXTURE = "BentNormalTexture"  # authored, wired to nothing (UsdPreviewSurface has no input for it)
USD_THICKNESS_TEXTURE = "ThicknessTexture"  # authored, wired to nothing (as BentNormalTexture)
USD_CURVATURE_TEXTURE = "CurvatureTexture"  # authored, wired to nothing (as BentNormalTexture)
USD_DOME_LIGHT = "Environment"
# UV primvar name; the reader's varname is a string connected to this Material
# input (inputs:varname is string-typed in the Sdr definition since USD 21.11).
USD_ST_PRIMVAR = "st"
USD_ST_MATERIAL_INPUT = "frame:stPrimvarName"
# Baked atlases are not tileable: clamp keeps the bilinear filter from reading
# the opposite edge of the image at a chart touching the border.
USD_TEXTURE_WRAP = "clamp"
# Normal maps store n * 0.5 + 0.5; UsdUVTexture returns texel * scale + bias,
# so (2, 2, 2, 1) and (-1, -1, -1, 0) decode to [-1, 1] (UsdPreviewSurface spec,
# checked by usdShadeValidators:NormalMapTextureValidator).
USD_NORMAL_MAP_SCALE = (2.0, 2.0, 2.0, 1.0)
USD_NORMAL_MAP_BIAS = (-1.0, -1.0, -1.0, 0.0)
# A missing normal texture reads as the unperturbed tangent-space normal (0, 0, 1).
USD_NORMAL_MAP_FALLBACK = (0.5, 0.5, 1.0, 1.0)
# Namespace of the custom attributes on the Material (height scale/bias, Phong inputs).
USD_CUSTOM_NAMESPACE = "lopoly"
# Tangent w must be exactly a bitangent sign (glTF/MikkTSpace convention).
TANGENT_SIGN_VALUES = (-1.0, 1.0)
# First bytes of a binary crate file (how read-back tells usdc from usda).
USD_CRATE_MAGIC = b"PXR-USDC"

# --- Bake ----------------------------------------------------------------
# Supersampling patterns of the texel rasteriser: a regular n x n grid of
# sub-cell centres inside each texel (n = 1, 2, 4), so the mean of a texel's
# samples is its centre and the pattern is the same on every run.
SAMPLES_PER_TEXEL_CHOICES = (1, 4, 16)
# Hi-poly scenes of at least this many triangles get Embree's low-quality BVH (scene and geometry
# RTC_BUILD_QUALITY_LOW: a two-level, Morton-built structure), which builds faster and traces rays
# slower: for a big hi-poly the build outweighs the bake's rays, for a small one the rays outweigh
# the build (the measurements are in this constant's commit message).
EMBREE_LOW_QUALITY_MIN_TRIANGLES = 500_000
# Rays are handed to Embree in chunks of at most this size (float32 copies made
# per chunk, inside the worker thread, so the numpy work overlaps Embree's);
# 64k rays keep a chunk's temporaries (a few MB) near the cache while a chunk is still
# large enough that its per-call overhead does not count (lopoly/bench/bench_bake.py).
RAY_CHUNK = 65_536
# Chunks shrink towards the end of a cast (parallel.guided_chunks), down to this many rays, so
# that the threads finish together even when another thread (the bake's dilation map) took
# one of the cores for a while: with equal chunks a core could sit idle for up to one chunk.
RAY_CHUNK_MIN = 8_192
# Below this many points a closest-point call stays in-process: pyembree2
# rebuilds its BVH on every call and the worker processes cost a round trip.
CLOSEST_PARALLEL_MIN_POINTS = 100_000
# A triangle whose Gram determinant is below this fraction of |e0|^2 |e1|^2
# (sin^2 of its smallest angle, ~1e-12 = angle 1e-6 rad) is treated as a segment
# by the closest-point routine, so no division by ~0 can produce NaN.
CLOSEST_DEGENERATE_REL = 1e-12
# A point query's float32 radius is kept this much (relative, and absolute in the scene frame whose
# diagonal is 0.7-1.4) above the best float64 distance, so float32 rounding of Embree's boxes never
# culls a triangle as near as the best found (point_query.py).
POINT_QUERY_RADIUS_SLACK = 1e-6
# A closest-point worker asked for triangles and barycentrics only refines its points in blocks
# of this many, with block-sized scratch for the points and distances it does not return.
CLOSEST_REFINE_BLOCK = 65_536
# UVs beyond this magnitude mark a triangle invalid for the rasteriser (it covers
# nothing): edge-function products of larger sample-space coordinates could
# overflow float64, and no real layout is a million maps wide.
UV_MAX_ABS = 1e6

# --- Tangents ------------------------------------------------------------
# MikkTSpace's NotZero(x) is |x| > FLT_MIN. We keep the float32 constant (not a float64 epsilon)
# so "zero uv area" / "zero derivative" are decided as in the reference wherever float32 can tell.
MIKK_NOT_ZERO = 1.1754943508222875e-38  # FLT_MIN
# Tangent frames must be unit and orthogonal to unit normals. float64 projection leaves ~1e-15;
# 1e-6 leaves room for float32 normals, which are unit only to ~1e-7. A computed tangent further
# than this from unit length (overflow, cancelled sum) is replaced by the perpendicular fallback.
TANGENT_UNIT_TOL = 1e-6
# Fallback tangent: the x axis made orthogonal to N, or the y axis when that leaves less than this
# squared length (N within 45 deg of x), so the fallback is never ill-conditioned.
TANGENT_FALLBACK_MIN_SQ = 0.5
# Cross-check against Blender's calc_tangents (lopoly/bench/check_tangents_blender.py): a corner
# agrees when its tangent is within this angle; float32 vs float64 arithmetic and Blender's
# fast_acosf (max error 4.5e-5 rad) move directions by ~1e-4 deg, so 0.1 deg only fails on a real
# difference in welding, grouping or orientation.
TANGENT_BLENDER_MAX_ANGLE_DEG = 0.1
# ... and this fraction of corners must agree (in direction and in sign) for the port to pass.
TANGENT_BLENDER_MIN_FRACTION = 0.999

# --- Bake (maps) -----------------------------------------------------------
# Interpolated normals/tangents shorter than this are treated as undefined (opposite
# corner vectors cancelling); the flat normal is used instead of dividing by ~0.
BAKE_MIN_VECTOR_LENGTH = 1e-12
# At one sample per texel, a layout whose triangles overlap in UV at no more than this fraction of
# its samples (a few stray texels where an unwrap's charts touch) keeps only the first sample of
# each such texel (bake.texels.first_per_texel), so the whole map takes the one-sample-per-texel
# path; more overlap (stacked or mirrored UVs) keeps every sample, their values averaged per texel.
BAKE_STRAY_OVERLAP_FRACTION = 1e-3
# |det [T B N]| below this fraction of |T||B||N| is a singular frame (degenerate UVs).
BAKE_MIN_BASIS_DET = 1e-8
# Ambient-occlusion rays start this fraction of the hi-poly's bbox diagonal off the hit point,
# along its interpolated normal (bake.surface_maps), for the reason SHADOW_RAY_OFFSET_REL gives.
AO_RAY_OFFSET_REL = 1e-5
# Curvature map (bake.surface_maps.curvature_range): |H| at this percentile of the samples maps to
# 0 / 1, so the few texels of a sharp crease or a noisy vertex saturate instead of flattening the
# rest of the map to 0.5; a range below CURVATURE_MIN_RANGE_REL / bbox diagonal (a flat surface,
# where every |H| is rounding noise) is raised to it, which keeps the division defined.
CURVATURE_RANGE_PERCENTILE = 99.0
CURVATURE_MIN_RANGE_REL = 1e-6

# --- Scene and environment cube maps (pipeline/scene.py, pipeline/environment/cubemap.py) ---
# Lights per scene: the validator's renderer draws at most 4 directional lights and
# 4 shadow maps per draw (validator/scene.py MAX_LIGHTS, MAX_SHADOW_MAPS).
SCENE_MAX_LIGHTS = 4
# Cube face side in texels (the default, 128, is scene.cubemap_resolution in pipeline/schema.py):
# 8 keeps at least two glossy levels; 2048 bounds the bake (25 M rays).
CUBEMAP_MIN_RESOLUTION = 8
CUBEMAP_MAX_RESOLUTION = 2048
# Level 0 is traced on an n x n grid of sub-texel centres per texel and box-averaged:
# 2 x 2 removes most stair-stepping on silhouettes of the surrounding assets for 4x the
# rays (6 faces x (2 N)^2 rays for face size N).
CUBEMAP_SUPERSAMPLE = 2
# Shadow rays start this fraction of the scene's bbox diagonal off the hit surface, along
# its normal: float32 Embree positions are good to ~1e-7 of the extent, so 1e-5 clears
# self-intersection ("shadow acne") with a gap no bake texel can resolve.
SHADOW_RAY_OFFSET_REL = 1e-5
# Glossy prefiltering quadrature per output texel: rings equally spaced in the Phong
# lobe's cumulative distribution (each ring carries the same weight) x spokes per ring.
# 12 x 24 = 288 samples keeps ~3 samples per source texel inside the lobe (the lobe's
# radius is ~2 source texels at every level), so the result is smooth; the cost is 288
# bilinear lookups per output texel (the level-1 pass dominates).
GLOSSY_RINGS = 12
GLOSSY_SPOKES = 24
# A glossy level L exists while its Phong exponent 2 / theta_L^2 - 2 stays >= 0, i.e. its
# lobe radius theta_L = (pi/2) 2^L / N <= 1 rad (sqrt(2 / (s + 2)) never exceeds 1): the
# last level is 2 x 2 per face for power-of-two N.
GLOSSY_MAX_LOBE_RADIUS = 1.0
# Latlong images get height = LATLONG_HEIGHT_PER_FACE * face size (width = 2 x height,
# OpenEXR latlong): pi / (2N) per pixel equals a cube texel at the face centre.
LATLONG_HEIGHT_PER_FACE = 2
# Ambient term of the bake's shading: the cosine-weighted mean of the environment over the
# upper hemisphere, from this many Fibonacci-spiral directions (deterministic; the mean of a
# smooth sky converges to < 1e-3 relative at 1024).
AMBIENT_SAMPLES = 1024

# HiPolyScene(persistent_rays=False) casts each ray from this far behind its origin (in Embree
# space, where the bbox diagonal is 0.7-1.4): pyembree2 ignores a surface at t = 0, embreex
# reports it. A surface up to ~1e-6 diagonals behind the origin then counts as t = 0.
RAY_REWIND = 2.0 ** -20

# Closest points of at most CLOSEST_NEAR_MAX_POINTS points on a mesh of at least
# CLOSEST_NEAR_MIN_TRIANGLES: pyembree2 builds its BVH (it does on every call) over the triangles
# within a reach of the points only (queries._closest_near), not over the whole mesh.
# The reach starts at CLOSEST_NEAR_REACH (Embree space: the bbox diagonal is 0.7-1.4) and grows
# 4x per round; past CLOSEST_NEAR_MAX_SHARE of the triangles the whole mesh is used. The points'
# grid has at most CLOSEST_NEAR_GRID cells per side.
CLOSEST_NEAR_MAX_POINTS = 20_000
CLOSEST_NEAR_MIN_TRIANGLES = 20_000
CLOSEST_NEAR_REACH = 2.0 ** -7
CLOSEST_NEAR_MAX_SHARE = 0.5
CLOSEST_NEAR_GRID = 256
# Triangles per block whose bounding box lets the candidate pass skip them all at once (the bake's
# hi-poly is in Morton order, so a block's box is small); the candidate set is the same as
# without blocks (queries._closest_near).
CLOSEST_NEAR_BLOCK = 64
CLOSEST_NEAR_BLOCK_CELLS = 512  # a block box over more cells is not scanned; its triangles are tested

# glibc malloc in the asset worker processes (pipeline/compute/allocator.py): allocations up to this
# size come from the heap, and up to MALLOC_TRIM_THRESHOLD of freed heap is kept instead of
# returned to the OS, so that one stage's temporaries reuse the pages of the previous one's
# (the trim threshold is set well above what a 2048^2 bake frees).
MALLOC_MMAP_THRESHOLD = 64 << 20
MALLOC_TRIM_THRESHOLD = 1 << 30

# --- Build runner (pipeline/run/batch.py, pipeline/run/progress.py, pipeline/run/events.py) ---
# The parent imports every stage module before forking workers only when some worker starts
# after the first ones (more pending assets than --jobs): those inherit the modules instead of
# importing them again. With at most --jobs assets, each worker imports what its stages need
# when they run, so a single asset's first stage is not held back by the others' libraries.
# When set, this environment variable names a file the build appends one JSON line per batch
# event to (kind, asset, stage, wall time, seconds since the lopoly process was launched):
# how "time to first stage" and stage start times are measured.
EVENT_LOG_ENV = "LOPOLY_EVENT_LOG"
# Non-terminal output (CI logs): once an asset has run this long, each stage it starts is
# printed on one line, and a stage still running prints a line again every STAGE_HEARTBEAT_S.
# Shorter assets print nothing until the summary, as before.
STAGE_LOG_AFTER_S = 5.0
STAGE_HEARTBEAT_S = 30.0
# A stage's fractional progress (pipeline/compute/stage_progress.py) goes from the worker to the
# display at most this often: a loop may report on every step without flooding the pipe.
STAGE_PROGRESS_INTERVAL_S = 0.25
# A hand-made lo-poly's own uvs (surface.uv.own_layout): corners beyond [0, 1] by more than this
# count as out of range; overlaps are counted on a grid of texel centres of at most this size.
OWN_UV_RANGE_TOL = 1e-6
OWN_UV_CHECK_RESOLUTION = 512
