# brdfd. daemon/health (stats counters, Modbus TCP) is its own library so it
# can be tested and fuzzed alone.
subdir('health')

# SHA-256 for content-addressed scene ids (GNU Nettle, Debian nettle-dev).
nettle_dep = dependency('nettle', required : false)
if not nettle_dep.found()
  error(def_missing.format('nettle (SHA-256)', 'nettle-dev'))
endif

brdfd_sources = files(
  'audit.c',
  'cache.c',
  'config.c',
  'conn.c',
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

brdfd_exe = executable('brdfd', brdfd_sources,
  c_args : ['-DBRDFD_VERSION="' + meson.project_version() + '"'],
  dependencies : [proto_dep, core_dep, health_dep, nettle_dep, systemd_dep, thread_dep, m_dep],
  install : true,
  install_dir : get_option('sbindir'))
