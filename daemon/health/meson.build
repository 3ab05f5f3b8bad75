# daemon/health: service counters (stats), the Modbus TCP status server
# (modbus) and the sd_notify/watchdog helpers (notify). Its own library so
# the tests and the fuzz harness link it without the daemon.
health_version = meson.project_version().split('.')
health_args = [
  '-DBRDFD_VERSION_MAJOR=' + health_version[0],
  '-DBRDFD_VERSION_MINOR=' + health_version[1],
  '-DBRDFD_VERSION_PATCH=' + health_version[2],
]
health_deps = [thread_dep, core_dep, modbus_dep, systemd_dep]

health_lib = static_library('brdfhealth',
  files('stats.c', 'modbus.c', 'notify.c'),
  c_args : health_args,
  dependencies : health_deps)
health_dep = declare_dependency(link_with : health_lib,
  include_directories : include_directories('.'), dependencies : health_deps)
