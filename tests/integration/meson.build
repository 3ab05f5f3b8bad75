# tests/integration: the real brdfd process over the real socket, driven by
# a C test client on the framing library (raw frames, so broken ones too).
tclient_lib = static_library('tclient', files('tclient.c'),
  dependencies : [proto_dep, m_dep, thread_dep])
tclient_dep = declare_dependency(link_with : tclient_lib,
  include_directories : include_directories('.'),
  dependencies : [proto_dep, m_dep, thread_dep])

integration_env = ['ASAN_OPTIONS=abort_on_error=1:detect_leaks=1',
                   'UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1']

foreach t : ['protocol', 'render', 'lifecycle', 'isolation', 'clip', 'progressive', 'shared']
  exe = executable('test_' + t, files('test_' + t + '.c'),
    dependencies : [tclient_dep])
  test('integration_' + t, exe, args : [brdfd_exe], suite : 'integration',
    timeout : 600, is_parallel : false, env : integration_env)
endforeach

# review28: renders whose replies cannot be queued, through brdfd-faults
# (daemon/meson.build: brdfd with the test-only BRDFD_FAULT_SEND hook).
test('integration_sendfail', executable('test_sendfail', files('test_sendfail.c'),
    dependencies : [tclient_dep]),
  args : [brdfd_faults_exe], suite : 'integration', timeout : 600, is_parallel : false,
  env : integration_env)

# Issue 12: deadlines, per-uid limit, upload memory, descriptors, refusals
# and brdfctl --timeout (needs brdfctl too).
test('integration_conn', executable('test_conn', files('test_conn.c'),
  dependencies : [tclient_dep]),
  args : [brdfd_exe, brdfctl], depends : [brdfctl], suite : 'integration',
  timeout : 600, is_parallel : false, env : integration_env)

# proto/brdfd.proto and PROTOCOL.md read against the daemon's behaviour.
test('integration_contract', executable('test_contract', files('test_contract.c'),
    dependencies : [tclient_dep]),
  args : [brdfd_exe, files('../../proto/brdfd.proto', '../../proto/PROTOCOL.md')],
  suite : 'integration', timeout : 600, is_parallel : false, env : integration_env)

# Issue 12.15: many short renders, cancels, disconnects and a drain;
# exactly one terminal reply per request.
test('integration_stress', executable('test_stress', files('test_stress.c'),
    dependencies : [tclient_dep]),
  args : [brdfd_exe], suite : 'integration', timeout : 900, is_parallel : false,
  env : integration_env)

test('integration_config', find_program('test_config.sh'),
  args : [brdfd_exe, files('../../daemon/brdfd.conf.example')],
  suite : 'integration', timeout : 120, env : integration_env)

# The framing library alone (proto/frame.c), no daemon.
test('proto_frame', executable('test_frame', files('test_frame.c'),
  dependencies : [tclient_dep]), suite : 'unit', timeout : 60)

# Issue 19: the audit trail's records (stderr form) for every event kind,
# their MESSAGE_IDs against docs/operations.md, peers_refused in Stats.
test('integration_audit', executable('test_audit', files('test_audit.c'),
    dependencies : [tclient_dep]),
  args : [brdfd_exe, files('../../docs/operations.md')],
  suite : 'integration', timeout : 300, is_parallel : false, env : integration_env)
