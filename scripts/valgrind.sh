#!/bin/bash
# The integration suite under valgrind memcheck (issue 8):
#   scripts/valgrind.sh [MESON_TEST_ARGS...]   e.g. faults-raw to run one test
# Builds build-vg without sanitizers (valgrind and ASan exclude each other)
# and runs `meson test --suite integration` with valgrind as the wrapper.
# The tests start brdfd themselves (fork + exec of the built binary), so
# valgrind follows exec into every program of the build tree
# (--trace-children) and skips system programs (exrheader, python3, ...).
# Any memcheck error or definite/indirect leak in the daemon, the client or
# a test makes that process exit 1, which fails its test.
# integration_lifecycle runs only when named (see below).
# Exit status: meson test's (0 = zero errors, zero leaks). Logs:
# $build/meson-logs/vg-wrapped.json and vg-scripted.json (scripts/test.sh
# counts them in its closing line).
set -eu
cd "$(dirname "$0")/.."
build=${VG_BUILD_DIR:-build-vg}

if ! command -v valgrind >/dev/null; then
        echo "valgrind.sh: valgrind is required (Debian package valgrind)" >&2
        exit 1
fi
if [ ! -f "$build/build.ninja" ]; then
        meson setup "$build" -Db_sanitize=none -Dbuildtype=debugoptimized >/dev/null
fi
meson compile -C "$build" -j "${JOBS:-2}" | tail -1

vg="valgrind --error-exitcode=1 --leak-check=full --errors-for-leak-kinds=definite,indirect"
vg="$vg --show-leak-kinds=definite,indirect --suppressions=$PWD/tests/valgrind.supp"
vg="$vg --trace-children=yes --trace-children-skip=/usr/*,/bin/*,/sbin/*"
vg="$vg --child-silent-after-fork=yes --num-callers=30 --quiet"
# memcheck runs one thread at a time; its default lock is unfair, and a
# render worker spinning in Embree starved the event loop for a minute
# (a SIGHUP reload was not handled until the render had ended by its time
# budget: integration_isolation failed in CI). Fair scheduling hands the
# CPU round-robin, as the kernel would.
vg="$vg --fair-sched=yes"

# Every test's own timeout x 4: memcheck runs code 20-50x slower, but the
# tests' waits are long already (they are sized for ASan on 2 loaded cores).
# ASAN_OPTIONS/UBSAN_OPTIONS set by the tests are harmless without ASan.
# Shell-script tests (tests/faults/faults.sh) are not run under the wrapper:
# memcheck would report bash's own leaks. They put FAULTS_WRAPPER in front
# of every brdfd and brdfctl they start instead.
# The C integration tests' own waits (replies, READY=1, the daemon's exit)
# scale by the same factor (tests/integration/tclient.c): a loaded machine
# failed integration_render and integration_conn on those waits alone.
export BRDFD_TEST_TIME_SCALE=${BRDFD_TEST_TIME_SCALE:-4}
start=$(date +%s)
status=0
mapfile -t all < <(meson test -C "$build" --list --suite integration 2>/dev/null |
        sed -n 's|^.* / ||p')
wrapped=() scripted=()
for t in "${all[@]}"; do
        case $t in
        # Its drain choreography (a render must still be running when the
        # next request arrives after SIGTERM) is timing-bound and does not
        # hold at memcheck's speed; its memory behaviour is checked by
        # ASan/LSan in the main run (the daemon must exit 0 there).
        integration_lifecycle) [ $# -gt 0 ] && wrapped+=("$t") ;;
        faults-brdfctl-*) scripted+=("$t") ;;
        # pytest runs in Debian's python3 (a system program): memcheck would
        # run the interpreter itself, and it dies with SIGILL on an
        # instruction of numpy/OpenImageIO's builds that valgrind 3.19 does
        # not emulate. The package is pure Python; the daemon it talks to
        # is checked under memcheck by every other test here.
        python-client) ;;
        *) wrapped+=("$t") ;;
        esac
done
if [ $# -gt 0 ]; then # only the tests named on the command line
        keep() { local x; for x in "${@:2}"; do [ "$x" = "$1" ] && return 0; done; return 1; }
        w=() s=()
        for t in "${wrapped[@]}"; do keep "$t" "$@" && w+=("$t"); done
        for t in "${scripted[@]}"; do keep "$t" "$@" && s+=("$t"); done
        wrapped=("${w[@]}") scripted=("${s[@]}")
fi
if [ ${#wrapped[@]} -gt 0 ]; then
        meson test -C "$build" --num-processes 1 --timeout-multiplier 4 --logbase vg-wrapped \
                --wrapper "$vg" --print-errorlogs "${wrapped[@]}" || status=$?
fi
if [ ${#scripted[@]} -gt 0 ]; then
        FAULTS_WRAPPER="$vg" meson test -C "$build" --num-processes 1 --timeout-multiplier 4 \
                --logbase vg-scripted --print-errorlogs "${scripted[@]}" || status=$?
fi
echo "valgrind.sh: ${#wrapped[@]} + ${#scripted[@]} integration tests under memcheck: exit $status, $(( $(date +%s) - start )) s"
exit $status
