# client/python: the Python package `brdfd`, pure Python over the wire
# protocol. brdfd_pb2.py (+ .pyi for mypy) is generated from
# proto/brdfd.proto at build time by protoc, so the .proto stays the single
# source of truth (docs/python.md says why not a ctypes binding).
# Debian: python3-protobuf, python3-numpy, python3-openimageio,
# protobuf-compiler (scripts/install-deps.sh).
pymod = import('python')
py_modules = ['google.protobuf', 'numpy', 'OpenImageIO']
# The interpreter on PATH may be a private one (pyenv) without Debian's
# modules: fall back to Debian's own.
brdfd_py = pymod.find_installation('python3', modules : py_modules, required : false)
if not brdfd_py.found()
  brdfd_py = pymod.find_installation('/usr/bin/python3', modules : py_modules, required : false)
endif
protoc = find_program('protoc', required : false)

if brdfd_py.found() and protoc.found()
  subdir('brdfd')
  # PYTHONPATH for tests that import the package from the build tree.
  brdfd_py_path = meson.current_build_dir()
else
  warning('Python client not built: needs protoc (protobuf-compiler) and python3 with ' +
          'google.protobuf, numpy, OpenImageIO (python3-protobuf python3-numpy ' +
          'python3-openimageio); scripts/install-deps.sh installs them')
  brdfd_py_path = ''
endif
