unit_tests = {
  'error' : files('test_error.c'),
}
foreach name, src : unit_tests
  exe = executable('test_' + name, src, dependencies : [core_dep])
  test(name, exe, suite : 'unit', timeout : 120)
endforeach
