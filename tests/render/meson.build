# tests/render: the renderer's unit tests (scene, closed-form images,
# furnace, determinism, cancellation, plan, EXR/PNG) and the file checks
# with the reference tools (exrheader, iinfo, idiff).
rtest_lib = static_library('rtest', files('rtest.c'), dependencies : [core_dep])
rtest_dep = declare_dependency(link_with : rtest_lib, dependencies : [core_dep],
  include_directories : include_directories('.'))

render_tests = {
  'scene' : 'test_scene.c',
  'closed_form' : 'test_closed_form.c',
  'furnace' : 'test_furnace.c',
  'pipeline' : 'test_pipeline.c',
  'lights' : 'test_lights.c',
  'terminator' : 'test_terminator.c',
  'opacity' : 'test_opacity.c',
  'clip' : 'test_clip.c',
  'colors' : 'test_colors.c',
  'exr_runs' : 'test_exr_runs.c',   # our deflate (exr_deflate.c) against zlib's inflate
}
render_test_exes = {}
foreach name, src : render_tests
  exe = executable('test_render_' + name, files(src), dependencies : [rtest_dep])
  test('render_' + name, exe, suite : 'unit', timeout : 300,
    workdir : meson.current_build_dir())
  render_test_exes += { name : exe }
endforeach

exr_sample = executable('exr_sample', files('exr_sample.c'), dependencies : [rtest_dep])
sh = find_program('sh')
test('render_exr_tools', sh, args : [files('exr_tools.sh'), exr_sample],
  suite : 'unit', timeout : 300)

# The cut mesh with a hole, checked by iinfo --stats (issue 15).
test('render_clip_iinfo', sh, args : [files('clip_tools.sh'), render_test_exes['clip']],
  suite : 'unit', timeout : 300)
