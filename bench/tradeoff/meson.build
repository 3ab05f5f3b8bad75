# bench/tradeoff: the measuring program behind bench/report (issue 9).
# `bench/report` builds it, runs it and writes docs/report.md; the test
# below runs `bench/report --quick` into a temporary directory and fails
# when the report it wrote is inconsistent.
tradeoff_exe = executable('tradeoff',
  files('main.c', 'lobe.c', 'stability.c', 'scenes.c'),
  dependencies : [core_dep, brdfctl_common_dep, jsonc_dep, m_dep],
  install : false)
