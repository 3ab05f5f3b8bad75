# tests/brdf: the BRDF core (engineer "brdf"). Suite 'unit'.
brdf_tests = {
  'brdf-norm' : 'test_brdf_norm.c',
  'brdf-paper' : 'test_brdf_paper.c',
  'brdf-props' : 'test_brdf_props.c',
  'brdf-sample' : 'test_brdf_sample.c',
}
foreach name, src : brdf_tests
  exe = executable('test-' + name, src,
    dependencies : core_dep)
  test(name, exe, suite : 'unit', timeout : 600)
endforeach
