# tests/fuzz: libFuzzer harnesses (issue 8), one per attack surface:
#   request  frames + protobuf-c + the daemon's request validation
#   scene    scene JSON files (client)
#   mesh     mesh import over assimp (client)
#   modbus   the Modbus TCP request path (daemon/health)
#
# Normal build (gcc): each harness is linked with replay.c's main() and
# replays corpus/<target>/ and regress/<target>/ as a 'unit' test, so every
# crash ever found stays fixed.
# -Dfuzz=true (clang, scripts/fuzz.sh): the same harnesses become libFuzzer
# binaries, and a bounded run of each is a 'slow' test (FUZZ_SECONDS,
# default 60). scripts/fuzz.sh also sets CFLAGS=-fsanitize=fuzzer-no-link
# so the libraries under test carry coverage instrumentation.
fuzz_enabled = get_option('fuzz')
if fuzz_enabled and cc.get_id() != 'clang'
  error('-Dfuzz=true needs clang: CC=clang meson setup build-fuzz -Dfuzz=true (scripts/fuzz.sh)')
endif

fs = import('fs')
fuzz_src_dir = meson.current_source_dir()
fuzz_c_args = cc.get_supported_arguments(['-Wno-missing-field-initializers'])
if fuzz_enabled
  fuzz_c_args += ['-fsanitize=fuzzer']
  fuzz_link_args = ['-fsanitize=fuzzer']
  fuzz_main = []
else
  fuzz_link_args = []
  fuzz_main = files('replay.c')
endif

fuzz_targets = {}

# The daemon's validation code lives in its executable's sources; the
# harness compiles the pure ones (no sockets, no event loop) itself.
if is_variable('brdfd_exe') and is_variable('nettle_dep')
  fuzz_daemon_src = files(
    '../../daemon/upload.c',
    '../../daemon/job.c',
    '../../daemon/cache.c',
    '../../daemon/config.c',
    '../../daemon/log.c',
    '../../daemon/loop.c',
    '../../daemon/pool.c',
    '../../daemon/shmimage.c',
  )
  fuzz_targets += {'request' : executable('fuzz_request',
    [files('fuzz_request.c'), fuzz_daemon_src, fuzz_main],
    c_args : fuzz_c_args, link_args : fuzz_link_args,
    include_directories : include_directories('../../daemon'),
    dependencies : [proto_dep, core_dep, health_dep, nettle_dep, systemd_dep, thread_dep, m_dep])}
endif

if is_variable('brdfctl_common_dep')
  fuzz_targets += {'scene' : executable('fuzz_scene',
    [files('fuzz_scene.c'), fuzz_main],
    c_args : fuzz_c_args, link_args : fuzz_link_args,
    dependencies : [brdfctl_common_dep])}
  fuzz_targets += {'mesh' : executable('fuzz_mesh',
    [files('fuzz_mesh.c'), fuzz_main],
    c_args : fuzz_c_args, link_args : fuzz_link_args,
    dependencies : [brdfctl_common_dep])}
endif

fuzz_targets += {'modbus' : executable('fuzz_modbus',
  [files('fuzz_modbus.c'), fuzz_main],
  c_args : fuzz_c_args, link_args : fuzz_link_args,
  dependencies : [health_dep])}

fuzz_run = find_program('run-fuzz.sh')
foreach name, exe : fuzz_targets
  corpus = fuzz_src_dir / 'corpus' / name
  regress = fuzz_src_dir / 'regress' / name
  if fuzz_enabled
    # A bounded libFuzzer run over a copy of the seed corpus; the committed
    # corpus is never written. Crashes land in build-fuzz/fuzz-out/<name>/.
    test('fuzz-' + name, fuzz_run,
      args : [exe.full_path(), name, corpus, regress,
              meson.current_build_dir() / 'fuzz-out' / name],
      depends : [exe], suite : 'slow', timeout : 3600)
  else
    test('fuzz-replay-' + name, exe, args : [corpus, regress],
      env : ['UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1',
             'ASAN_OPTIONS=abort_on_error=1:detect_leaks=1:strict_string_checks=1:fast_unwind_on_malloc=0',
             'LSAN_OPTIONS=suppressions=' + fuzz_src_dir / 'lsan.supp' + ':print_suppressions=0'],
      suite : 'unit', timeout : 300)
    # Findings still open in other modules (docs/reliability-findings.md):
    # each input must still fail; when one passes, its bug is fixed and
    # the input moves to regress/.
    if fs.is_dir(fuzz_src_dir / 'open' / name)
      test('fuzz-open-' + name, exe, args : ['--open', fuzz_src_dir / 'open' / name],
        env : ['UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=0',
               'ASAN_OPTIONS=detect_leaks=0'],
        suite : 'unit', timeout : 300)
    endif
  endif
endforeach
