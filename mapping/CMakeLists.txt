# mapping: SurfaceProjector (SIMD rasterizer, Embree reference, published baselines).
cfrp_module(cfrp_mapping
  SOURCES
    surface_projector.cc
    raster_projector.cc
    embree_projector.cc
    internal/raster_frame.cc
    internal/raster_common.cc
    internal/raster_scalar.cc
    internal/raster_sse2.cc
    internal/raster_avx2.cc
    internal/raster_avx512.cc
    internal/baseline_projectors.cc
    registration.cc
    fibre_estimator.cc
    fibre_mapping.cc
    exporters.cc
    exporters_map.cc
    fusion_map.cc
    coverage.cc
    deviation.cc
    structure_tensor.cc
    angle_lut.cc
  DEPS cfrp_geometry ${OpenCV_LIBS})
target_link_libraries(cfrp_mapping PRIVATE embree)
# Only this file may contain AVX2/FMA code; it runs after a run-time CPU check. No contraction
# to FMA anywhere, so the AVX2 and SSE2 kernels round identically.
set_source_files_properties(internal/raster_avx2.cc PROPERTIES
  COMPILE_OPTIONS "-mavx2;-mfma;-ffp-contract=off;-O3")
set_source_files_properties(internal/raster_avx512.cc PROPERTIES
  COMPILE_OPTIONS "-mavx512f;-mavx512dq;-ffp-contract=off;-O3")
set_source_files_properties(internal/raster_sse2.cc internal/raster_scalar.cc
  internal/raster_frame.cc internal/baseline_projectors.cc PROPERTIES
  COMPILE_OPTIONS "-ffp-contract=off;-O3")
# The batched per-pixel fits (internal/cone_fit.h) and the forward projection (target clones)
# are loops over SIMD lanes:
# -O3 vectorises them, and -fno-trapping-math lets min/max and selects become vector blends (no
# code here enables floating-point traps).
set_source_files_properties(fibre_mapping.cc registration.cc PROPERTIES COMPILE_OPTIONS "-O3;-fno-trapping-math")
