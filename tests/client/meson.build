# tests/client: unit tests of the scene loader and mesh importer (suite
# 'unit'), and brdfctl through a real brdfd (suite 'integration').
client_test_inc = include_directories('.')

client_test_mesh_exe = executable('test_client_mesh', files('test_mesh.c'),
  dependencies : [brdfctl_common_dep], include_directories : client_test_inc)
test('client-mesh', client_test_mesh_exe, args : [meson.project_source_root() / 'client/demo/femur.off'],
  suite : 'unit', timeout : 120)

# Header checks before assimp (PLY grammar, counts vs file size, NaN
# normals); a PLY importer hang (finding 3) shows as this test's timeout.
client_test_mesh_header_exe = executable('test_client_mesh_header', files('test_mesh_header.c'),
  dependencies : [brdfctl_common_dep], include_directories : client_test_inc)
test('client-mesh-header', client_test_mesh_header_exe, suite : 'unit', timeout : 120)

# The importer's child process: same arrays as in process, time limit.
client_test_mesh_fork_exe = executable('test_client_mesh_fork', files('test_mesh_fork.c'),
  dependencies : [brdfctl_common_dep, thread_dep], include_directories : client_test_inc)
test('client-mesh-fork', client_test_mesh_fork_exe,
  args : [meson.project_source_root() / 'client/demo/femur.off'], suite : 'unit', timeout : 120)

client_test_scenefile_exe = executable('test_client_scenefile', files('test_scenefile.c'),
  dependencies : [brdfctl_common_dep], include_directories : client_test_inc)
test('client-scenefile', client_test_scenefile_exe,
  args : [meson.project_source_root() / 'client/demo/femur-six-models.json', brdfctl],
  depends : [brdfctl], suite : 'unit', timeout : 120)

# The persistent mesh cache (client/meshcache.c): hits bit-equal to an
# import, a changed file with size and mtime restored re-imported, every
# truncation and a flipped byte at every offset of an entry recovered, the
# size bound and LRU order, an unusable directory.
client_test_meshcache_exe = executable('test_client_meshcache', files('test_meshcache.c'),
  dependencies : [brdfctl_common_dep], include_directories : client_test_inc)
test('client-meshcache', client_test_meshcache_exe,
  args : [meson.project_source_root() / 'client/demo/femur.off'], suite : 'unit', timeout : 300)

client_test_exrread_exe = executable('test_client_exrread', files('test_exrread.c'),
  dependencies : [brdfctl_common_dep], include_directories : client_test_inc)
test('client-exrread', client_test_exrread_exe, suite : 'unit', timeout : 60)

# libbrdfclient's EXR decode (brdfc_exr_info/decode, the Python client's):
# every layer, half/float, each lossless compression, a crop, permuted
# channel order, 1 and 2 threads; bad sizes; truncated and flipped bytes.
client_test_exrdecode_exe = executable('test_client_exrdecode', files('test_exrdecode.c'),
  dependencies : [brdfctl_common_dep], include_directories : client_test_inc)
test('client-exrdecode', client_test_exrdecode_exe, suite : 'unit', timeout : 120)

# Integration: brdfctl against a real brdfd on a private socket.
client_python3 = find_program('python3')
test('client-cli', client_python3,
  args : [files('test_cli.py'), brdfctl, brdfd_exe, meson.project_source_root()],
  suite : 'integration', timeout : 900, is_parallel : false)

# The mesh cache through brdfctl and a real brdfd: a warm render skips the
# importer (strace: no importer process) with the same scene id and pixels,
# changed files, corrupt entries, the size bound, two brdfctl processes
# filling one cache, an unusable XDG_CACHE_HOME.
test('client-cache', client_python3,
  args : [files('test_cache.py'), brdfctl, brdfd_exe, meson.project_source_root()],
  suite : 'integration', timeout : 900, is_parallel : false)

# brdfctl never fails silently: every failing exit path prints a reason,
# and with --json one JSON document (issue 12.15). No daemon needed.
test('client-exits', client_python3, args : [files('test_exits.py'), brdfctl],
  suite : 'unit', timeout : 300)

# Outputs that never destroy files and waits that always end (issue 13,
# items 5-11): special targets, modes, all-or-nothing, FIFO scenes, hung
# imports in render and batch, signals during imports.
test('client-outputs', client_python3,
  args : [files('test_outputs.py'), brdfctl, brdfd_exe, meson.project_source_root()],
  suite : 'integration', timeout : 900, is_parallel : false)

# Views, orbits and contact sheets (issue 15.6): --view against single-view
# scenes (idiff), orbit frames and one upload (the daemon's counters), the
# sheet's layout and labels, bad input.
test('client-views', client_python3,
  args : [files('test_views.py'), brdfctl, brdfd_exe, meson.project_source_root()],
  suite : 'integration', timeout : 900, is_parallel : false)

# Patient-space precision (issue 16): a sphere and an icosphere shifted by
# 1e5 and 1e6 render as at the origin (double reference, clip plane, rect
# light, path integrator, compare), read back by oiiotool.
test('client-precision', client_python3,
  args : [files('test_precision.py'), brdfctl, brdfd_exe, meson.project_source_root()],
  suite : 'integration', timeout : 600, is_parallel : false)

# The scene cache charges what renders build on a scene (a clip's
# material sub-scenes): cache_bytes grows by them; under a budget that
# holds only the scene they are dropped at the render's end, not the
# scene (brdfctl stats, idiff against a large-budget render).
test('client-scene-cache', client_python3,
  args : [files('test_scene_cache.py'), brdfctl, brdfd_exe, meson.project_source_root()],
  suite : 'integration', timeout : 600, is_parallel : false)

# Per-vertex colours (issue 15.4): PLY, OBJ, glTF and COFF quads against
# kd c (ambient + E / pi) from the barycentrics (oiiotool reads the
# pixels), scene ids, CGAL's coloured meshes, bad colours.
test('client-colors', client_python3,
  args : [files('test_colors.py'), brdfctl, brdfd_exe, meson.project_source_root()],
  suite : 'integration', timeout : 600, is_parallel : false)

# Progressive previews (issue 14.5): --png-every numbered and replaced,
# the EXR equal to a plain render (idiff), bad patterns.
test('client-progressive', client_python3,
  args : [files('test_progressive.py'), brdfctl, brdfd_exe, meson.project_source_root()],
  suite : 'integration', timeout : 600, is_parallel : false)

# Remote use: a real sshd on loopback forwarding a Unix socket (SKIP, exit
# 77, only when openssh is not installed).
test('client-ssh', client_python3,
  args : [files('test_ssh.py'), brdfctl, brdfd_exe, meson.project_source_root()],
  suite : 'integration', timeout : 300, is_parallel : false)

# docs/scene.schema.json against the loader (SKIP without python3-jsonschema).
test('client-schema', client_python3,
  args : [files('test_schema.py'), brdfctl, meson.project_source_root()],
  suite : 'unit', timeout : 300)

# The C library itself against a real brdfd (SHA-256 scene ids via Nettle).
client_test_lib_exe = executable('test_client_lib', files('test_libclient.c'),
  dependencies : [brdfclient_dep, dependency('nettle'), thread_dep, m_dep],
  include_directories : client_test_inc)
test('client-lib', client_test_lib_exe, args : [brdfd_exe], suite : 'integration', timeout : 300,
  is_parallel : false)

# DICOM Secondary Capture (issue 16, "Out"): brdfctl render --dicom checked
# by dcmdump, dciodvfy and pydicom (pixels equal to the PNG's), and the
# DICOM options' refusals. SKIP only without dcmtk, dicom3tools or pydicom.
# test_dicom_encode: the encoder alone, for the Multi-frame True Color SC
# the command line does not write yet, and its refusals.
client_test_dicom_encode_exe = executable('test_dicom_encode', files('test_dicom_encode.c'),
  dependencies : [brdfctl_common_dep, brdfctl_dicom_dep], include_directories : client_test_inc)
test('client-dicom', client_python3,
  args : [files('test_dicom.py'), brdfctl, brdfd_exe, meson.project_source_root(),
          client_test_dicom_encode_exe],
  suite : 'integration', timeout : 600, is_parallel : false)

# C-STORE to a real Orthanc PACS on loopback (render --send, send, and the
# failures: PACS down, wrong called AE title, hung peer, the same instance
# twice). 'slow': Orthanc is a heavy peer, not run under memcheck.
test('client-pacs', client_python3,
  args : [files('test_pacs.py'), brdfctl, brdfd_exe, meson.project_source_root()],
  suite : 'slow', timeout : 900, is_parallel : false)

# Volumes to surfaces (issue 16): label maps, scans, DICOM series through
# brdfctl and a real brdfd. VTK under memcheck would take far too long, so
# 'slow' (not run under valgrind). Only in builds with -Dvolumes.
# The DICOM check reads pydicom's sample series with pydicom and numpy
# (python3-pydicom, --test): Debian's interpreter where PATH's lacks them.
volumes_py = import('python').find_installation('python3', modules : ['pydicom', 'numpy'], required : false)
if not volumes_py.found()
  volumes_py = import('python').find_installation('/usr/bin/python3', modules : ['pydicom', 'numpy'],
                                                  required : false)
endif
if vtk_dep.found()
  test('client-volumes', volumes_py.found() ? volumes_py : client_python3,
    args : [files('test_volumes.py'), brdfctl, brdfd_exe, meson.project_source_root()],
    suite : 'slow', timeout : 900, is_parallel : false)
endif
