#!/usr/bin/env bash
# Sets up and runs the whole test suite (the README's test command; .ci/run
# calls this script). Builds with warnings as errors and, by default, with
# AddressSanitizer + UndefinedBehaviorSanitizer.
#   scripts/test.sh                    all suites (unit, integration, slow)
#   scripts/test.sh --suite unit       one suite (any meson test argument)
#   SANITIZE=none scripts/test.sh      without sanitizers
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
set -e
python3 scripts/test-summary.py "$builddir/meson-logs/testlog.json" || rc=1
exit $rc
