# The package in the build tree: the sources copied next to the generated
# protobuf module, so PYTHONPATH=<build>/client/python imports it.
brdfd_py_sources = ['__init__.py', '_wire.py', '_export.py', 'errors.py', 'scene.py',
                    'client.py', 'result.py', '_exrlib.py', 'py.typed']
brdfd_py_copies = []
foreach s : brdfd_py_sources
  brdfd_py_copies += configure_file(input : s, output : s, copy : true)
endforeach
brdfd_py.install_sources(files(brdfd_py_sources), subdir : 'brdfd')
brdfd_py_config = configure_file(input : '_config.py.in', output : '_config.py',
  configuration : {'BRDFCTL_INSTALLED' : get_option('prefix') / get_option('bindir') / 'brdfctl',
                   # libbrdfclient by its soname (meson's soversion: the major version)
                   'BRDFCLIENT_INSTALLED' : get_option('prefix') / get_option('libdir') /
                                            'libbrdfclient.so.' + meson.project_version().split('.')[0],
                   'BRDFCLIENT_BUILD' : brdfclient_lib.full_path(),
                   'BUILD_PKGDIR' : meson.current_build_dir()})
brdfd_py.install_sources(brdfd_py_config, subdir : 'brdfd')

brdfd_pb2 = custom_target('brdfd-pb2',
  input : meson.project_source_root() / 'proto/brdfd.proto',
  output : ['brdfd_pb2.py', 'brdfd_pb2.pyi'],
  command : [protoc, '--proto_path=' + meson.project_source_root() / 'proto',
             '--python_out=@OUTDIR@', '--pyi_out=@OUTDIR@', '@INPUT@'],
  build_by_default : true,
  install : true,
  install_dir : brdfd_py.get_install_dir() / 'brdfd')
