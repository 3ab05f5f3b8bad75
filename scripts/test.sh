#!/usr/bin/env bash
# Sets up and runs the whole test suite (the README's test command; .ci/run
# calls this script). Builds with warnings as errors and, by default, with
# AddressSanitizer + UndefinedBehaviorSanitizer.
#   scripts/test.sh                    all suites (unit, integration, slow)
#   scripts/test.sh --suite unit       one suite (any meson test argument)
#   SANITIZE=none scripts/test.sh      without sanitizers
#   FUZZ_SECONDS=0 / VALGRIND=0        skip the libFuzzer runs / the memcheck run
# With no suite argument it also runs, after the main suites, a bounded
# libFuzzer run of every harness (clang build in build-fuzz, scripts/fuzz.sh)
# and the integration suite under valgrind memcheck (build-vg,
# scripts/valgrind.sh). The closing line counts the main and memcheck runs
# (new fuzzing crashes are reported but do not gate: see below).
set -euo pipefail
cd "$(dirname "$0")/.."

scripts/install-deps.sh --test

builddir=${BUILDDIR:-build-test}
sanitize=${SANITIZE:-address,undefined}
opts=(-Dwerror=true -Dwarning_level=3 -Db_sanitize="$sanitize" -Dbuildtype=debugoptimized)
[ "$sanitize" != none ] && opts+=(-Db_lundef=false)

if [ -f "$builddir/build.ninja" ]; then
  meson setup --reconfigure "$builddir" "${opts[@]}" >/dev/null
else
  meson setup "$builddir" "${opts[@]}"
fi
meson compile -C "$builddir"

export ASAN_OPTIONS=${ASAN_OPTIONS:-abort_on_error=1:detect_leaks=1:strict_string_checks=1}
export UBSAN_OPTIONS=${UBSAN_OPTIONS:-halt_on_error=1:print_stacktrace=1}
export LSAN_OPTIONS=${LSAN_OPTIONS:-suppressions=$PWD/tests/lsan.supp:print_suppressions=0}

set +e
meson test -C "$builddir" --print-errorlogs --num-processes 2 "$@"
rc=$?
logs=("$builddir/meson-logs/testlog.json")
if [ $# -eq 0 ]; then
  fuzz_seconds=${FUZZ_SECONDS:-30}
  if [ "$fuzz_seconds" != 0 ]; then
    # Exploration finds new inputs by chance, so a crash found here is
    # reported loudly (inputs under build-fuzz/tests/fuzz/fuzz-out/*/crashes)
    # but does not fail the run: what gates is the replay of every corpus
    # and regression input (fuzz-replay-* in the unit suite above), where a
    # found crash goes once it is fixed. FUZZ_GATE=1 makes a crash fail too.
    echo "== libFuzzer: ${fuzz_seconds} s per harness (scripts/fuzz.sh)"
    # A harness that does not build (fuzz.sh exit 2) fails the run.
    fuzz_rc=0
    scripts/fuzz.sh "$fuzz_seconds" || fuzz_rc=$?
    if [ "$fuzz_rc" = 2 ]; then
      echo "== libFuzzer: the harnesses did not build (see the lines above)" >&2
      rc=1
    elif [ "$fuzz_rc" != 0 ]; then
      echo "== libFuzzer found NEW crashes: see the lines above and build-fuzz/tests/fuzz/fuzz-out/*/crashes/" >&2
      [ "${FUZZ_GATE:-0}" = 1 ] && rc=1
    fi
  fi
  if [ "${VALGRIND:-1}" != 0 ]; then
    echo "== valgrind memcheck: integration suite (scripts/valgrind.sh)"
    scripts/valgrind.sh || rc=1
    # meson names a wrapped run's log after the wrapper (vg-wrapped-valgrind.json).
    logs+=("${VG_BUILD_DIR:-build-vg}"/meson-logs/vg-*.json)
  fi
fi
set -e
python3 scripts/test-summary.py "${logs[@]}" || rc=1
exit $rc
