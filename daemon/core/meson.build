# The render core: a static library shared by the daemon, the tests and the
# benchmarks. Each module adds its sources here.
core_sources = files(
  'error.c',
  # brdf (engineer "brdf"): lobes, evaluators, normalization, sampling
  'brdf.c',
  'brdf_norm.c',
  'brdf_batch.c',
  'brdf_sample.c',
  'brdf_quad.c',
  # render (engineer "render"): scene, renderer, image, EXR/PNG writers
  'atomicfile.c',
  'image.c',
  'hugebuf.c',   # huge-page buffers, freed ones kept (image layers, EXR output)
  'exr.c',
  'cpu.c', # which wide instruction sets our own code may use
  'exr_deflate.c', # ZIP/ZIPS: our run-length deflate (EXR_DEFLATE_RUNS)
  'png.c',
  'preview.c',   # progressive frames (engineer "progressive"): fast 8-bit PNG
  'scene.c',
  'camera.c',
  'light.c',
  'render_plan.c',
  'render_clip.c',
  'render.c',
  'render_direct.c',
  'render_path.c',
  'render_opacity.c',
  'render_exr.c',
)

# validate_dep (proto/validate.h): the fixed limits and checks brdfctl shares.
zlib_dep = dependency('zlib')   # preview.c (zlib1g-dev, also pulled in by libpng-dev)
core_deps = [m_dep, thread_dep, embree_dep, openexr_dep, deflate_dep, isal_dep, png_dep, validate_dep, zlib_dep]

core_lib = static_library('rendercore', core_sources,
  dependencies : core_deps,
  include_directories : include_directories('.'))

core_dep = declare_dependency(link_with : core_lib,
  include_directories : include_directories('.'),
  dependencies : core_deps)
