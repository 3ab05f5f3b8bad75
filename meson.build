# brdfd: a rendering daemon for energy-conserving specular lighting models.
#
# Layout: daemon/core is the render core (BRDFs, scene, renderer, EXR/PNG
# writers), a static library linked by the daemon, the tests and the
# benchmarks, so that tests exercise the code the daemon runs.
project('brdfd', 'c',
  version : '0.1.0',
  license : 'MIT',
  meson_version : '>= 0.63',
  default_options : [
    'c_std=gnu11',
    'cpp_std=c++17',
    'warning_level=3',
    'buildtype=debugoptimized',
    'b_ndebug=if-release',
  ])

cc = meson.get_compiler('c')

add_project_arguments(
  cc.get_supported_arguments([
    '-D_GNU_SOURCE',
    '-Wshadow',
    '-Wstrict-prototypes',
    '-Wmissing-prototypes',
    '-Wformat=2',
    '-Wvla',
    '-Wno-unused-parameter',
    '-fno-strict-aliasing',
  ]),
  language : 'c')

# --- dependencies -----------------------------------------------------------
# Each failure names the Debian package that provides the dependency.
# scripts/install-deps.sh installs all of them.

def_missing = 'missing dependency @0@: install the Debian package @1@ (scripts/install-deps.sh installs everything)'

m_dep = cc.find_library('m', required : true)
thread_dep = dependency('threads')

# Embree 3: Debian ships no pkg-config file, so check the header and the
# library directly and read the version from the header.
embree_lib = cc.find_library('embree3', required : false)
if not embree_lib.found() or not cc.has_header('embree3/rtcore.h')
  error(def_missing.format('Embree 3', 'libembree-dev'))
endif
embree_version = cc.get_define('RTC_VERSION_STRING',
  prefix : '#include <embree3/rtcore_config.h>').strip('"')
if embree_version.version_compare('< 3.12')
  error('Embree >= 3.12 is required, found ' + embree_version + ' (libembree-dev)')
endif
message('Embree: ' + embree_version)
embree_dep = declare_dependency(dependencies : embree_lib, version : embree_version)

# OpenEXRCore: the C API only. pkg-config's OpenEXR lists the C++ libraries
# too, so take its include path and link OpenEXRCore alone.
openexr_pc = dependency('OpenEXR', version : '>= 3.1', required : false)
if not openexr_pc.found()
  error(def_missing.format('OpenEXR (OpenEXRCore)', 'libopenexr-dev'))
endif
openexr_libdir = openexr_pc.get_variable(pkgconfig : 'libdir')
openexr_suffix = openexr_pc.get_variable(pkgconfig : 'libsuffix', default_value : '')
openexrcore_lib = cc.find_library('OpenEXRCore' + openexr_suffix,
  dirs : [openexr_libdir], required : false)
if not openexrcore_lib.found()
  openexrcore_lib = cc.find_library('OpenEXRCore', dirs : [openexr_libdir], required : false)
endif
if not openexrcore_lib.found()
  error(def_missing.format('OpenEXRCore', 'libopenexr-dev'))
endif
openexr_dep = declare_dependency(
  dependencies : [openexr_pc.partial_dependency(compile_args : true, includes : true), openexrcore_lib],
  version : openexr_pc.version())
message('OpenEXRCore: ' + openexr_pc.version())

deps_spec = {
  'libmodbus' : ['>= 3.1.6', 'libmodbus-dev'],
  'libsystemd' : ['>= 247', 'libsystemd-dev'],
  'libprotobuf-c' : ['>= 1.4', 'libprotobuf-c-dev'],
  'json-c' : ['>= 0.15', 'libjson-c-dev'],
  'assimp' : ['>= 5.0', 'libassimp-dev'],
  'libpng' : ['>= 1.6', 'libpng-dev'],
  'nettle' : ['>= 3.4', 'nettle-dev'],
  'libmicrohttpd' : ['>= 0.9.71', 'libmicrohttpd-dev'],
  'cairo' : ['>= 1.16', 'libcairo2-dev'],
  'libdeflate' : ['>= 1.7', 'libdeflate-dev'],
  'libisal' : ['>= 2.30', 'libisal-dev'],
}
found = {}
foreach name, spec : deps_spec
  d = dependency(name, version : spec[0], required : false)
  if not d.found()
    error(def_missing.format(name + ' ' + spec[0], spec[1]))
  endif
  found += {name : d}
endforeach
modbus_dep = found['libmodbus']
systemd_dep = found['libsystemd']
protobufc_dep = found['libprotobuf-c']
jsonc_dep = found['json-c']
assimp_dep = found['assimp']
png_dep = found['libpng']
nettle_dep = found['nettle']
mhd_dep = found['libmicrohttpd']
deflate_dep = found['libdeflate']   # ZIP/ZIPS EXR chunks, for comparison (daemon/core/exr.c)
isal_dep = found['libisal']         # ZIP/ZIPS EXR chunks, the default deflate (daemon/core/exr.c)
cairo_dep = found['cairo']   # brdfctl's contact sheets (text through cairo's FreeType backend)

protoc_c = find_program('protoc-c', required : false)
if not protoc_c.found()
  error(def_missing.format('protoc-c', 'protobuf-c-compiler'))
endif

# Volumes (segmentations, scans) to surfaces in brdfctl: VTK 9, a thin C++
# file behind a C header (client/volume.h). Debian's VTK has CMake files
# only; the libraries are found directly (faster and without the CMake
# package's optional MPI/Java/Qt lookups).
vtk_dep = dependency('', required : false)
vtk_modules = ['IOImage', 'DICOMParser', 'FiltersCore', 'FiltersGeneral', 'CommonExecutionModel',
               'CommonDataModel', 'CommonTransforms', 'CommonMath', 'CommonCore', 'CommonMisc',
               'CommonSystem', 'sys']
if not get_option('volumes').disabled() and add_languages('cpp', required : get_option('volumes'), native : false)
  cxx = meson.get_compiler('cpp')
  vtk_inc = '/usr/include/vtk-9.1'
  vtk_libs = []
  vtk_ok = cxx.has_header('vtkDiscreteFlyingEdges3D.h', args : ['-I' + vtk_inc])
  foreach m : vtk_modules
    l = cxx.find_library('vtk' + m + '-9.1', required : false)
    vtk_ok = vtk_ok and l.found()
    vtk_libs += l
  endforeach
  if vtk_ok
    vtk_dep = declare_dependency(dependencies : vtk_libs, compile_args : ['-isystem', vtk_inc], version : '9.1')
  elif get_option('volumes').enabled()
    error(def_missing.format('VTK 9.1 (-Dvolumes=enabled)', 'libvtk9-dev'))
  endif
endif

summary({
  'Embree' : embree_version,
  'OpenEXRCore' : openexr_pc.version(),
  'libmodbus' : modbus_dep.version(),
  'libsystemd' : systemd_dep.version(),
  'protobuf-c' : protobufc_dep.version(),
  'protoc-c' : protoc_c.full_path(),
  'json-c' : jsonc_dep.version(),
  'assimp (client only)' : assimp_dep.version(),
  'libpng' : png_dep.version(),
  'nettle (SHA-256)' : nettle_dep.version(),
  'cairo (client only)' : cairo_dep.version(),
  'libdeflate (EXR zip, comparison)' : deflate_dep.version(),
  'ISA-L igzip (EXR zip)' : isal_dep.version(),
  'VTK (brdfctl volumes)' : vtk_dep.found() ? vtk_dep.version() : 'no (-Dvolumes: scene files cannot load volumes)',
}, section : 'Dependencies')

# --- the parts ---------------------------------------------------------------
subdir('proto')
subdir('daemon/core')
subdir('daemon')
subdir('client')
subdir('systemd')
subdir('docs')
subdir('bench')
# brdfctl's persistent mesh cache is off in every test (BRDFCTL_CACHE_MAX=0):
# tests of imports need the import to run, and a test run must not fill the
# user's ~/.cache. tests/client/test_cache.py and test_meshcache.c turn it on
# in a directory of their own.
add_test_setup('default', env : {'BRDFCTL_CACHE_MAX' : '0'}, is_default : true)
subdir('tests')
