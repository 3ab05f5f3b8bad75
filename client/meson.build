# client: libbrdfclient (installed, with its header and a pkg-config file),
# brdfctl built on it, and the scene-file/mesh-import code brdfctl and the
# tests share.
client_inc = include_directories('.')

brdfclient_lib = library('brdfclient', files('client.c', 'sceneid.c', 'exrdecode.c'),
  dependencies : [proto_dep, dependency('nettle'), openexr_dep, thread_dep],
  include_directories : client_inc,
  c_args : ['-DBRDFC_VERSION="' + meson.project_version() + '"'],
  version : meson.project_version(),
  link_args : ['-Wl,--version-script=' + meson.current_source_dir() / 'brdfclient.map'],
  link_depends : files('brdfclient.map'),
  install : true)
install_headers('brdfclient.h')
import('pkgconfig').generate(brdfclient_lib,
  name : 'brdfclient',
  description : 'Client library for the brdfd rendering daemon',
  subdirs : [])

brdfclient_dep = declare_dependency(link_with : brdfclient_lib,
  include_directories : client_inc)

# Scene files (json-c), mesh import (assimp), EXR decoding for previews:
# brdfctl's own code, a static library so the unit tests link the same code.
# Volumes: client/volume.cc with VTK, or volume_none.c (errors naming
# -Dvolumes) when brdfd is built without it.
volume_src = vtk_dep.found() ? files('volume.cc') : files('volume_none.c')
nettle_dep = dependency('nettle')
# assimp's part of the import (mesh_assimp.c) is a library of its own:
# brdfctl loads it as a module (client/modules.c).
brdfctl_lib = static_library('brdfctl-common',
  files('mesh.c', 'meshcache.c', 'scenefile.c', 'jsonstrict.c', 'exrread.c', 'coverage.c', 'colortable.c'),
  dependencies : [brdfclient_dep, core_dep, jsonc_dep, m_dep, thread_dep, nettle_dep],
  include_directories : client_inc)
brdfctl_assimp_lib = static_library('brdfctl-assimp-static', files('mesh_assimp.c'),
  dependencies : [brdfclient_dep, core_dep, assimp_dep, m_dep], include_directories : client_inc)
# Without volumes and assimp (brdfctl itself: client/modules.c loads them).
brdfctl_base_dep = declare_dependency(link_with : brdfctl_lib,
  include_directories : client_inc,
  dependencies : [brdfclient_dep, core_dep, jsonc_dep, m_dep, thread_dep, nettle_dep])
# With assimp linked (the volume module, the tests).
brdfctl_import_dep = declare_dependency(link_with : [brdfctl_lib, brdfctl_assimp_lib],
  include_directories : client_inc,
  dependencies : [brdfclient_dep, core_dep, jsonc_dep, assimp_dep, m_dep, thread_dep, nettle_dep])
brdfctl_volume_lib = static_library('brdfctl-volume-static', volume_src,
  dependencies : [brdfctl_import_dep, vtk_dep], include_directories : client_inc)
# The tests link the volume and assimp code directly.
brdfctl_common_dep = declare_dependency(link_with : [brdfctl_lib, brdfctl_volume_lib, brdfctl_assimp_lib],
  include_directories : client_inc,
  dependencies : [brdfclient_dep, core_dep, jsonc_dep, assimp_dep, m_dep, vtk_dep, thread_dep, nettle_dep])

# brdfctl's VTK, DCMTK, assimp and cairo code as modules loaded on first
# use (client/modules.c): a process start without VTK's and DCMTK's ~50
# shared libraries is ~28 ms of CPU shorter, without assimp's and cairo's
# (16 more) a few ms more: most of a warm render's client time.
brdfctl_module_dir = get_option('libdir') / 'brdfd'
brdfctl_module_args = ['-DBRDFCTL_MODULE_DIR="' + get_option('prefix') / brdfctl_module_dir + '"',
                       '-DBRDFCTL_MODULE_RELDIR="../' + brdfctl_module_dir + '"']
brdfctl_modules = []
if vtk_dep.found()
  brdfctl_modules += shared_module('brdfctl-volume', files('volume.cc'),
    name_prefix : '', cpp_args : ['-DBRDFCTL_MODULE'],
    gnu_symbol_visibility : 'hidden', link_args : ['-Wl,-Bsymbolic'],
    dependencies : [brdfctl_import_dep, vtk_dep], include_directories : client_inc,
    install : true, install_dir : brdfctl_module_dir)
endif
# brdfclient.h's types and the core's error.c only: no shared library of
# the build tree linked, so the module has no build-tree RUNPATH (ld.so's
# reading of one in dlopen is a memcheck false positive).
brdfctl_modules += shared_module('brdfctl-assimp', files('mesh_assimp.c'),
  name_prefix : '', c_args : ['-DBRDFCTL_MODULE'],
  gnu_symbol_visibility : 'hidden', link_args : ['-Wl,-Bsymbolic'],
  dependencies : [brdfclient_dep.partial_dependency(includes : true), core_dep.partial_dependency(includes : true),
                  assimp_dep, m_dep],
  link_with : core_lib, include_directories : client_inc,
  install : true, install_dir : brdfctl_module_dir)
brdfctl_modules += shared_module('brdfctl-sheet', files('sheet.c'),
  name_prefix : '', c_args : ['-DBRDFCTL_MODULE'],
  gnu_symbol_visibility : 'hidden', link_args : ['-Wl,-Bsymbolic'],
  dependencies : [cairo_dep, m_dep], include_directories : client_inc,
  install : true, install_dir : brdfctl_module_dir)

demo_install_dir = get_option('datadir') / 'brdfd' / 'demo'
install_data(files('demo/femur.off', 'demo/femur-six-models.json', 'demo/femur-six-views.json', 'demo/README'),
  install_dir : demo_install_dir, install_tag : 'runtime')

# DICOM output and C-STORE (docs/brdfctl.md "Clinical use"): DCMTK, C++,
# in one translation unit behind client/dicom.h. The cpp language is for
# this library alone; the daemon, libbrdfclient and the rest stay C.
# Debian's dcmtk.pc names sndfile and the other private dependencies of
# every DCMTK module, so the four libraries used are found directly.
add_languages('cpp', native : false, required : true)
cpp = meson.get_compiler('cpp')
dcmtk_libs = []
foreach l : ['dcmnet', 'dcmdata', 'oflog', 'ofstd']
  lib = cpp.find_library(l, required : false)
  if not lib.found()
    error(def_missing.format('DCMTK lib' + l, 'libdcmtk-dev'))
  endif
  dcmtk_libs += lib
endforeach
if not cpp.has_header('dcmtk/dcmnet/assoc.h')
  error(def_missing.format('DCMTK headers', 'libdcmtk-dev'))
endif
dcmtk_dep = declare_dependency(dependencies : dcmtk_libs)
brdfctl_dicom_lib = static_library('brdfctl-dicom', files('dicom.cpp'),
  dependencies : [dcmtk_dep, core_dep.partial_dependency(includes : true)],
  include_directories : client_inc)
brdfctl_dicom_dep = declare_dependency(link_with : brdfctl_dicom_lib,
  include_directories : client_inc, dependencies : [dcmtk_dep])
brdfctl_modules += shared_module('brdfctl-dicom', files('dicom.cpp'),
  name_prefix : '', cpp_args : ['-DBRDFCTL_MODULE'],
  gnu_symbol_visibility : 'hidden', link_args : ['-Wl,-Bsymbolic'],
  dependencies : [dcmtk_dep, core_dep], include_directories : client_inc,
  install : true, install_dir : brdfctl_module_dir)

brdfctl = executable('brdfctl',
  files('brdfctl.c', 'cmd_info.c', 'cmd_render.c', 'cmd_batch.c', 'slurm.c', 'cmd_send.c', 'render_job.c',
        'output.c', 'cmd_export.c', 'frames.c', 'modules.c') + (vtk_dep.found() ? [] : files('volume_none.c')),
  dependencies : [brdfctl_base_dep, thread_dep, cc.find_library('dl', required : false)],
  c_args : ['-DBRDFC_VERSION="' + meson.project_version() + '"',
            '-DBRDFCTL_DEMO_SOURCE="' + meson.current_source_dir() / 'demo' + '"',
            '-DBRDFCTL_DEMO_INSTALLED="' + get_option('prefix') / demo_install_dir + '"'] + brdfctl_module_args +
           (vtk_dep.found() ? [] : ['-DBRDFCTL_NO_VOLUME_MODULE']),
  install : true)
subdir('python')
