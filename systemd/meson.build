# systemd units: brdfd.socket, brdfd.service (bindir substituted) and the
# sysusers.d file for the client group. Installed to the systemd unit
# directory: -Dsystemd_unit_dir=..., else systemd.pc's
# systemdsystemunitdir, else /lib/systemd/system.
systemd_pc = dependency('systemd', required : false)
unit_dir = get_option('systemd_unit_dir')
if unit_dir == ''
  unit_dir = systemd_pc.found() ? systemd_pc.get_variable(pkgconfig : 'systemdsystemunitdir',
    default_value : '/lib/systemd/system') : '/lib/systemd/system'
endif
sysusers_dir = systemd_pc.found() ? systemd_pc.get_variable(pkgconfig : 'sysusersdir',
  default_value : '/usr/lib/sysusers.d') : '/usr/lib/sysusers.d'

unit_conf = configuration_data()
# daemon/meson.build installs brdfd to sbindir.
unit_conf.set('sbindir', get_option('prefix') / get_option('sbindir'))
unit_conf.set('docdir', get_option('prefix') / get_option('datadir') / 'doc' / meson.project_name())

brdfd_service_unit = configure_file(input : 'brdfd.service.in', output : 'brdfd.service',
  configuration : unit_conf, install : true, install_dir : unit_dir)
brdfd_socket_unit = configure_file(input : 'brdfd.socket', output : 'brdfd.socket',
  configuration : unit_conf, install : true, install_dir : unit_dir)
install_data('brdfd.sysusers', rename : 'brdfd.conf', install_dir : sysusers_dir)
# The workstation side of docs/remote.md: a user unit for the SSH tunnel.
user_unit_dir = systemd_pc.found() ? systemd_pc.get_variable(pkgconfig : 'systemduserunitdir',
  default_value : '/usr/lib/systemd/user') : '/usr/lib/systemd/user'
brdfd_tunnel_unit = configure_file(input : 'brdfd-tunnel@.service', output : 'brdfd-tunnel@.service',
  configuration : unit_conf, install : true, install_dir : user_unit_dir)
brdfd_sysusers_file = files('brdfd.sysusers')
summary({'systemd units' : unit_dir, 'user units' : user_unit_dir, 'sysusers.d' : sysusers_dir}, section : 'Install')
