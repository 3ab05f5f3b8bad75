# What an operator reads on the installed system: the documents under the
# doc dir ($datadir/doc/brdfd, where the units' Documentation= points), the
# protocol and register map, the example configuration, the scene schema,
# and the man pages brdfd(8), brdfctl(1), brdfd.conf(5) (mdoc, checked with
# `mandoc -T lint` by tests/install). The list the install test expects is
# tests/install/expected.txt: add a file here and there together.
doc_dir = get_option('datadir') / 'doc' / meson.project_name()

install_data(
  files('operations.md', 'daemon.md', 'brdfctl.md', 'scene-format.md',
        'scene.schema.json', 'remote.md', 'brdf.md', 'render.md',
        'reliability.md', 'ARCHITECTURE.md', 'python.md', 'batch.md'),
  install_dir : doc_dir)
install_data(
  files('../proto/PROTOCOL.md', '../proto/MODBUS.md', '../proto/brdfd.proto',
        '../daemon/brdfd.conf.example'),
  install_dir : doc_dir)

install_man(files('man/brdfd.8', 'man/brdfctl.1', 'man/brdfd.conf.5'))
