# The units under a real systemd in systemd-nspawn (slow suite; exit 77
# where nspawn cannot run). brdfd-drop: DropScene through libbrdfclient.
brdfd_drop = executable('brdfd-drop', 'drop_scene.c', dependencies : [brdfclient_dep])
test('systemd-nspawn', find_program('test_nspawn.sh'),
  args : [meson.project_source_root(), meson.project_build_root()],
  depends : [brdfd_drop],
  suite : 'slow', timeout : 900, is_parallel : false)
