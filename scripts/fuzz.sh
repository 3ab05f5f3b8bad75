#!/bin/bash
# Bounded libFuzzer runs of every harness in tests/fuzz (issue 8).
#   scripts/fuzz.sh [SECONDS]     (default 60 per target)
# Sets up build-fuzz with clang, libFuzzer, ASan and UBSan (the libraries
# under test get coverage instrumentation through CFLAGS), builds the
# harnesses and runs each for SECONDS through `meson test --suite slow`.
# Prints executions and crashes per target; exits 1 on any crash, 2 when a
# harness does not build.
# Crash inputs: build-fuzz/tests/fuzz/fuzz-out/<target>/crashes/.
set -eu
cd "$(dirname "$0")/.."
secs=${1:-60}
build=${FUZZ_BUILD_DIR:-build-fuzz}

if ! command -v clang >/dev/null; then
        echo "fuzz.sh: clang is required (Debian package clang)" >&2
        exit 1
fi
if [ ! -f "$build/build.ninja" ]; then
        CC=clang CXX=clang++ CFLAGS=-fsanitize=fuzzer-no-link CXXFLAGS=-fsanitize=fuzzer-no-link meson setup "$build" \
                -Dfuzz=true -Db_sanitize=address,undefined -Db_lundef=false \
                -Dbuildtype=debugoptimized >/dev/null
fi
targets=$(cd tests/fuzz && ls -d corpus/*/ | xargs -n1 basename)
build_targets=()
tests=()
for t in $targets; do
        if meson introspect "$build" --targets | grep -q "\"fuzz_$t\""; then
                build_targets+=("tests/fuzz/fuzz_$t")
                tests+=("fuzz-$t")
        else
                echo "fuzz.sh: no target fuzz_$t in this build (its module is not built yet)" >&2
        fi
done
# A harness that does not build is not a crash: exit 2 with the build's
# own message (test.sh fails the run for it; before CXX was set, the
# client's C++ objects made meson link fuzz_scene and fuzz_mesh with g++,
# which has no -fsanitize=fuzzer, and no harness ran at all).
if ! meson compile -C "$build" -j "${JOBS:-2}" "${build_targets[@]}" >"$build/fuzz-build.log" 2>&1; then
        grep -E -m 20 'error|FAILED' "$build/fuzz-build.log" >&2 || tail -20 "$build/fuzz-build.log" >&2
        echo "fuzz.sh: the harnesses did not build (whole log: $build/fuzz-build.log)" >&2
        exit 2
fi
status=0
# meson test exits with the number of failed tests: any failure is 1 here
# (2 is a build that failed, above).
FUZZ_SECONDS=$secs meson test -C "$build" --suite slow --num-processes 1 \
        --print-errorlogs "${tests[@]}" >/dev/null || status=1
# One summary line per target (written by tests/fuzz/run-fuzz.sh).
grep -h '^fuzz ' "$build/meson-logs/testlog.txt" || true
exit $status
