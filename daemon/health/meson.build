# daemon/health: service counters (stats), the Modbus TCP status server
# (modbus) and the sd_notify/watchdog helpers (notify). Its own library so
# the tests and the fuzz harness link it without the daemon.
health_version = meson.project_version().split('.')
health_args = [
  '-DBRDFD_VERSION_MAJOR=' + health_version[0],
  '-DBRDFD_VERSION_MINOR=' + health_version[1],
  '-DBRDFD_VERSION_PATCH=' + health_version[2],
]
# Only the header of daemon/core/error.h (struct core_error) is used; see
# error_set.h for why the render core is not linked.
health_inc = include_directories('.', '../core')
health_deps = [thread_dep, modbus_dep, systemd_dep, mhd_dep]

health_lib = static_library('brdfhealth',
  files('stats.c', 'modbus.c', 'notify.c', 'metrics.c'),
  c_args : health_args,
  include_directories : health_inc,
  dependencies : health_deps)
health_dep = declare_dependency(link_with : health_lib,
  include_directories : health_inc, dependencies : health_deps)
