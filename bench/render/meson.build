# bench/render: render-bench prints the renderer's figures (docs/render.md);
# vs-embree-viewer.sh runs it beside Embree's own viewer --benchmark.
# Benchmarks, not tests: run them by hand or with `meson test --benchmark`.
render_bench = executable('render-bench',
  files('render_bench.c', 'floor.c', 'opacity_mech.c', '../../tests/render/rtest.c'),
  include_directories : include_directories('../../tests/render'),
  dependencies : [core_dep])
benchmark('render-bench', render_bench, args : ['--frames', '3'], timeout : 900)
