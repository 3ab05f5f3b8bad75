# tests/health: the Modbus status server, the sd_notify helpers and the
# systemd units. Expected version numbers come from meson's project version.
health_test_version = meson.project_version().split('.')
health_test_args = [
  '-DEXPECT_MAJOR=' + health_test_version[0],
  '-DEXPECT_MINOR=' + health_test_version[1],
  '-DEXPECT_PATCH=' + health_test_version[2],
]

test('health-modbus-validate',
  executable('test_modbus_validate', files('test_modbus_validate.c'),
    c_args : health_test_args, dependencies : [health_dep]),
  suite : 'unit', timeout : 120)

# Debian's mbpoll is the independent Modbus master (scripts/install-deps.sh
# --test installs it); without it the server test is skipped, not faked.
mbpoll = find_program('mbpoll', required : false)
health_server_exe = executable('test_modbus_server', files('test_modbus_server.c'),
  c_args : health_test_args, dependencies : [health_dep])
if mbpoll.found()
  test('health-modbus-server', health_server_exe, args : [mbpoll.full_path()],
    suite : 'unit', timeout : 180)
endif

test('health-notify',
  executable('test_notify', files('test_notify.c'), dependencies : [health_dep]),
  suite : 'unit', timeout : 60)

# The units. verify needs ExecStart's program to exist: the built daemon
# when daemon/meson.build defines brdfd_exe, else a stand-in that exists
# (the unit's own directives are what is being verified).
systemd_analyze = find_program('systemd-analyze', required : false)
if systemd_analyze.found() and is_variable('brdfd_service_unit')
  if is_variable('brdfd_exe')
    units_binary = brdfd_exe.full_path()
    units_depends = [brdfd_exe]
  else
    units_binary = find_program('true').full_path()
    units_depends = []
  endif
  test('health-units', find_program('test_units.sh'),
    args : [systemd_analyze.full_path(), brdfd_service_unit, brdfd_socket_unit,
            brdfd_sysusers_file, units_binary, '1.5'],
    depends : units_depends, suite : 'unit', timeout : 120)
endif

# proto/MODBUS.md's register table against modbus.h.
python3 = find_program('python3', required : false)
if python3.found()
  test('health-modbus-doc', python3,
    args : [files('check_modbus_doc.py'), meson.project_source_root() / 'proto' / 'MODBUS.md',
            meson.project_source_root() / 'daemon' / 'health' / 'modbus.h'],
    suite : 'unit', timeout : 30)
endif

# The real daemon: notify/watchdog, registers vs Stats, stalled Modbus
# clients, socket activation (suite integration).
socket_activate = find_program('systemd-socket-activate', required : false)
if python3.found() and mbpoll.found() and is_variable('brdfd_exe')
  daemon_health_args = [files('test_daemon_health.py'), '--brdfd', brdfd_exe.full_path(),
                        '--mbpoll', mbpoll.full_path()]
  daemon_health_depends = [brdfd_exe]
  if is_variable('brdfctl')
    daemon_health_args += ['--brdfctl', brdfctl.full_path()]
    daemon_health_depends += [brdfctl]
  endif
  if is_variable('brdfctl')
    daemon_health_args += ['--scene', files('sphere.json')]
  endif
  if socket_activate.found()
    daemon_health_args += ['--socket-activate', socket_activate.full_path()]
  endif
  test('health-daemon', python3, args : daemon_health_args, depends : daemon_health_depends,
    suite : 'integration', timeout : 600, is_parallel : false)
endif

# Benchmark, not a test: Modbus read round trips, alone and beside stalled
# clients. meson test --benchmark health-modbus-bench -v
benchmark('health-modbus-bench',
  executable('bench_modbus', files('bench_modbus.c'), dependencies : [health_dep]),
  timeout : 300)

# Issue 19: the metrics endpoint against promtool and Stats, and hostile
# HTTP clients beside a render (needs Debian prometheus for promtool).
promtool = find_program('promtool', required : false)
if python3.found() and promtool.found() and is_variable('brdfd_exe') and is_variable('brdfctl')
  test('health-metrics', python3,
    args : [files('test_metrics.py'), '--brdfd', brdfd_exe.full_path(),
            '--brdfctl', brdfctl.full_path(), '--promtool', promtool.full_path(),
            '--scene', files('sphere.json')],
    depends : [brdfd_exe, brdfctl], suite : 'integration', timeout : 600, is_parallel : false)
endif

# Issue 19, slow: a real Prometheus server scrapes the endpoint on loopback.
prometheus = find_program('prometheus', required : false)
if python3.found() and prometheus.found() and is_variable('brdfd_exe') and is_variable('brdfctl')
  test('health-prometheus', python3,
    args : [files('test_prometheus.py'), '--brdfd', brdfd_exe.full_path(),
            '--brdfctl', brdfctl.full_path(), '--prometheus', prometheus.full_path(),
            '--scene', files('sphere.json')],
    depends : [brdfd_exe, brdfctl], suite : 'slow', timeout : 600, is_parallel : false)
endif
