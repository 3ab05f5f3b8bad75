# bench/brdf: brdf-table (engineer "brdf"), the BRDF core's figures:
# Table 1, residuals, lobe errors, albedo maxima, ns per evaluation.
# A benchmark, not a test: run it by hand or with `meson test --benchmark`.
brdf_table = executable('brdf-table',
  files('brdf-table.c', 'bench_lobes.c'),
  dependencies : [core_dep, jsonc_dep, png_dep])
benchmark('brdf-table', brdf_table, args : ['--quick'], timeout : 600)
