# tests/faults (issue 8): the real daemon under faults.
#   test_faults   raw frames (tests/integration's tclient): clients killed
#                 mid-upload/mid-render, over-budget scene, malformed
#                 frames, slow loris, bad geometry
#   faults.sh     brdfctl end to end: daemon SIGKILLed and restarted on the
#                 same socket, unwritable output, full disk (tmpfs), broken
#                 mesh files
# tests/lsan.supp (third-party leaks only, e.g. assimp's importer on broken
# files) also when meson test runs without scripts/test.sh.
faults_env = ['ASAN_OPTIONS=abort_on_error=1:detect_leaks=1',
              'UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1',
              'LSAN_OPTIONS=suppressions=' + meson.project_source_root() / 'tests' / 'lsan.supp' + ':print_suppressions=0']

if is_variable('brdfd_exe') and is_variable('tclient_dep')
  test('faults-raw',
    executable('test_faults', files('test_faults.c'), dependencies : [tclient_dep]),
    args : [brdfd_exe], suite : 'integration', timeout : 900, is_parallel : false,
    env : faults_env)
endif

if is_variable('brdfd_exe') and is_variable('brdfctl')
  # One test per part, so the full-disk part alone can skip (77) where
  # mounting a tmpfs is not permitted.
  foreach part : ['daemon', 'disk', 'meshes']
    test('faults-brdfctl-' + part, find_program('faults.sh'),
      args : [brdfd_exe, brdfctl, meson.current_source_dir() / 'data', part],
      depends : [brdfd_exe, brdfctl], suite : 'integration', timeout : 900,
      is_parallel : false, env : faults_env)
  endforeach
endif
