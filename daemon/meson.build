# brdfd. daemon/health (stats counters, Modbus TCP) is its own library so it
# can be tested and fuzzed alone.
subdir('health')

# SHA-256 for content-addressed scene ids (GNU Nettle, Debian nettle-dev).
nettle_dep = dependency('nettle', required : false)
if not nettle_dep.found()
  error(def_missing.format('nettle (SHA-256)', 'nettle-dev'))
endif

brdfd_common_sources = files(
  'audit.c',
  'cache.c',
  'config.c',
  'handlers.c',
  'job.c',
  'listen.c',
  'log.c',
  'loop.c',
  'main.c',
  'queue.c',
  'shmimage.c',
  'pool.c',
  'upload.c',
)
brdfd_sources = brdfd_common_sources + files('conn.c')

brdfd_exe = executable('brdfd', brdfd_sources,
  c_args : ['-DBRDFD_VERSION="' + meson.project_version() + '"'],
  dependencies : [proto_dep, core_dep, health_dep, nettle_dep, systemd_dep, thread_dep, m_dep],
  install : true,
  install_dir : get_option('sbindir'))

# Test builds only, never installed: brdfd with the fault hook in conn.c
# (BRDFD_FAULT_SEND: frames of a named kind fail to be queued, as when
# the output buffer cannot grow), for tests/integration/test_sendfail.c.
# The other objects are brdfd's own; the production brdfd has no hook.
brdfd_faults_exe = executable('brdfd-faults', files('conn.c'),
  objects : brdfd_exe.extract_objects(brdfd_common_sources),
  c_args : ['-DBRDFD_VERSION="' + meson.project_version() + '"', '-DBRDFD_FAULTS'],
  dependencies : [proto_dep, core_dep, health_dep, nettle_dep, systemd_dep, thread_dep, m_dep],
  install : false)
