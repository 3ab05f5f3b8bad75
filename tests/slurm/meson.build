# Issue 17: brdfctl batch --slurm on a real single-node Slurm cluster
# (slurm-wlm + munge, started by the test under its temporary directory).
# Slow suite: it starts real daemons and runs for a minute or more; not run
# under valgrind. Skips (77) only when Slurm or munge is not installed.
test('slurm-batch', find_program('python3'),
  args : [files('test_slurm.py'), brdfctl, brdfd_exe, meson.project_source_root()],
  depends : [brdfctl, brdfd_exe], suite : 'slow', timeout : 1200, is_parallel : false)
