# bench/tradeoff: the measuring program behind bench/report (issue 9).
# `bench/report` builds it, runs it and writes docs/report.md; the test
# below runs `bench/report --quick` into a temporary directory (never
# docs/) with the tradeoff of this build, and fails when the report it
# wrote is inconsistent (missing rows, non-finite numbers, recommendations
# or Pareto fronts that disagree with the tables, missing plots).
tradeoff_exe = executable('tradeoff',
  files('main.c', 'lobe.c', 'stability.c', 'scenes.c'),
  dependencies : [core_dep, brdfctl_common_dep, jsonc_dep, m_dep],
  install : false)

report_args = ['--quick', '--tradeoff', tradeoff_exe, '--source-root', meson.project_source_root()]
# bench/brdf's brdf-table, when that folder defines it, cross-checks the
# lobe table (read by name so a rename there cannot break this file).
if is_variable('brdf_table')
  report_args += ['--brdf-table', get_variable('brdf_table')]
endif
report_prog = find_program('../report')
test('report-quick', report_prog,
  args : report_args,
  suite : 'slow',
  timeout : 600)
