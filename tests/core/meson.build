exe = executable('test_error', files('test_error.c'), dependencies : [core_dep])
test('error', exe, suite : 'unit', timeout : 60)
