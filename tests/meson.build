# Test suites, set per test with suite: 'unit' (render core, in-process),
# 'integration' (the real daemon through the real socket), 'slow' (fuzzing
# runs, load, valgrind). Run one with: meson test -C build --suite unit
# One folder per part; each part's owner keeps its own meson.build.
subdir('core')
subdir('brdf')
subdir('render')
subdir('integration')
subdir('client')
subdir('python')
subdir('health')
subdir('fuzz')
subdir('load')
subdir('faults')
subdir('install')
subdir('systemd')
subdir('slurm')
