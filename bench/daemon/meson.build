# bench/daemon: brdfd-bench prints the daemon's figures (docs/daemon.md):
# Hello round trip p50/p99, 1024x1024 through the daemon vs in-process,
# cached 1M-triangle re-render vs upload + first render. Figures only, no
# assertions: run it from a build without sanitizers,
#   meson setup build-rel --buildtype=release && meson compile -C build-rel
#   build-rel/bench/daemon/brdfd-bench build-rel/daemon/brdfd
# or `meson test --benchmark brdfd-bench`.
brdfd_bench = executable('brdfd-bench',
  files('bench_daemon.c', '../../tests/integration/tclient.c'),
  include_directories : include_directories('../../tests/integration'),
  dependencies : [proto_dep, core_dep, m_dep, thread_dep])
benchmark('brdfd-bench', brdfd_bench, args : [brdfd_exe], timeout : 1200)

# Issue 14.5: camera change -> first progressive frame (p50/p99) and frames/s
# while dragging (60 positions, supersede), on the cached demo femur:
#   build-rel/bench/daemon/brdfd-bench-interactive build-rel/daemon/brdfd client/demo/femur.off
brdfd_bench_interactive = executable('brdfd-bench-interactive',
  files('bench_interactive.c', '../../tests/integration/tclient.c'),
  include_directories : include_directories('../../tests/integration'),
  dependencies : [proto_dep, m_dep, thread_dep])
benchmark('brdfd-bench-interactive', brdfd_bench_interactive,
  args : [brdfd_exe, files('../../client/demo/femur.off')], timeout : 600)
