# tests/load (issue 8): 32 clients rendering concurrently through one
# daemon for LOAD_SECONDS (default 60); failures, peak RSS against the
# configured budget and latency fairness (suite 'slow').
if is_variable('brdfd_exe') and is_variable('brdfclient_dep')
  test('load-32-clients',
    executable('test_load', files('test_load.c'),
      dependencies : [brdfclient_dep, thread_dep, m_dep]),
    args : [brdfd_exe], suite : 'slow', timeout : 900, is_parallel : false,
    env : ['ASAN_OPTIONS=abort_on_error=1:detect_leaks=1',
           'UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1'])
endif
