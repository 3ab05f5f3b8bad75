# tests/client: unit tests of the scene loader and mesh importer (suite
# 'unit'), and brdfctl through a real brdfd (suite 'integration').
client_test_inc = include_directories('.')

test_mesh = executable('test_client_mesh', files('test_mesh.c'),
  dependencies : [brdfctl_common_dep], include_directories : client_test_inc)
test('client-mesh', test_mesh, args : [meson.project_source_root() / 'client/demo/femur.off'],
  suite : 'unit', timeout : 120)

test_scenefile = executable('test_client_scenefile', files('test_scenefile.c'),
  dependencies : [brdfctl_common_dep], include_directories : client_test_inc)
test('client-scenefile', test_scenefile,
  args : [meson.project_source_root() / 'client/demo/femur-six-models.json'],
  suite : 'unit', timeout : 120)

test_exrread = executable('test_client_exrread', files('test_exrread.c'),
  dependencies : [brdfctl_common_dep], include_directories : client_test_inc)
test('client-exrread', test_exrread, suite : 'unit', timeout : 60)

# Integration: brdfctl against a real brdfd on a private socket.
python3 = find_program('python3')
test('client-cli', python3,
  args : [files('test_cli.py'), brdfctl, brdfd_exe, meson.project_source_root()],
  suite : 'integration', timeout : 900, is_parallel : false)

# Remote use: a real sshd on loopback forwarding a Unix socket (SKIP, exit
# 77, only when openssh is not installed).
test('client-ssh', python3,
  args : [files('test_ssh.py'), brdfctl, brdfd_exe, meson.project_source_root()],
  suite : 'integration', timeout : 300, is_parallel : false)

# docs/scene.schema.json against the loader (SKIP without python3-jsonschema).
test('client-schema', python3,
  args : [files('test_schema.py'), brdfctl, meson.project_source_root()],
  suite : 'unit', timeout : 300)

# The C library itself against a real brdfd (SHA-256 scene ids via Nettle).
test_libclient = executable('test_client_lib', files('test_libclient.c'),
  dependencies : [brdfclient_dep, dependency('nettle'), thread_dep, m_dep],
  include_directories : client_test_inc)
test('client-lib', test_libclient, args : [brdfd_exe], suite : 'integration', timeout : 300,
  is_parallel : false)
