# What `meson install` puts on the system, checked in a --destdir tree.
test('install-tree', find_program('test_install.sh'),
  args : [meson.project_build_root(), meson.project_source_root()],
  depends : [brdfd_exe, brdfctl],
  suite : 'integration', timeout : 120)
