# Test suites: 'unit' (render core, in-process), 'integration' (the real
# daemon through the real socket), 'slow' (fuzzing runs, load, valgrind).
# Run one with: meson test -C build --suite unit
subdir('unit')
subdir('integration')
