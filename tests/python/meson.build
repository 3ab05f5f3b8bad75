# tests/python: the Python client (client/python) with pytest against a
# real brdfd (integration suite), a fake server for broken frames, the
# tutorial of docs/python.md, and mypy --strict on the package.
if brdfd_py_path != ''
  pytest_ok = run_command(brdfd_py, '-c', 'import pytest', check : false).returncode() == 0
  if pytest_ok
    py_env = environment()
    py_env.set('PYTHONPATH', brdfd_py_path)
    py_env.set('PYTHONDONTWRITEBYTECODE', '1')  # no __pycache__ in the source tree
    py_env.set('BRDFD_PY_BUILD', brdfd_py_path)
    py_env.set('BRDFD_EXE', brdfd_exe.full_path())
    py_env.set('BRDFCTL_EXE', brdfctl.full_path())
    # Scene.load and Mesh.from_file run this brdfctl (brdfctl export).
    py_env.set('BRDFCTL', brdfctl.full_path())
    py_env.set('BRDFD_SOURCE_ROOT', meson.project_source_root())
    # A sanitized libbrdfclient cannot be loaded into Debian's python3 (ASan
    # must come first in the process): the package decodes with OpenImageIO
    # there, and the tests of the library's decode skip (tests/client's
    # client-exrdecode checks that C under ASan and memcheck instead).
    if get_option('b_sanitize') != 'none'
      py_env.set('BRDFD_CLIENT_LIB', '')
      py_env.set('BRDFD_TEST_SANITIZED', '1')
    endif
    test('python-client', brdfd_py,
      args : ['-m', 'pytest', '-q', '-p', 'no:cacheprovider', '-o', 'faulthandler_timeout=600',
              meson.current_source_dir()],
      env : py_env, depends : [brdfd_pb2, brdfd_exe, brdfctl, brdfclient_lib],
      suite : 'integration', timeout : 900, is_parallel : false)
  else
    warning('tests/python skipped: pytest missing (python3-pytest, scripts/install-deps.sh --test)')
  endif
endif
