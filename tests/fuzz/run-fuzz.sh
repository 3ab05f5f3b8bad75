#!/bin/bash
# One bounded libFuzzer run of one harness (a 'slow' test of the fuzz
# build, also called by scripts/fuzz.sh).
#   run-fuzz.sh EXE NAME SEED_CORPUS REGRESS_DIR OUT_DIR
# FUZZ_SECONDS (default 60) bounds the run. The seed corpus is copied to
# OUT_DIR/corpus, which libFuzzer grows; the committed corpus is only read.
# Prints one summary line and exits non-zero when any input crashed.
set -u
exe=$1 name=$2 seeds=$3 regress=$4 out=$5
secs=${FUZZ_SECONDS:-60}
# Undefined behaviour is a crash, not a log line; leaks are crashes too.
export UBSAN_OPTIONS=${UBSAN_OPTIONS:-halt_on_error=1:print_stacktrace=1}
export ASAN_OPTIONS=${ASAN_OPTIONS:-detect_leaks=1:abort_on_error=1:strict_string_checks=1}
# Third-party leaks only (tests/fuzz/lsan.supp says which and why). The
# suppression matches libassimp.so on the allocation stack, which the fast
# frame-pointer unwinder loses inside libstdc++: unwind fully where assimp
# runs (slower, but a leak report must name its origin).
export LSAN_OPTIONS=suppressions=$(dirname "$0")/lsan.supp:print_suppressions=0
case $name in
mesh | scene) ASAN_OPTIONS=$ASAN_OPTIONS:fast_unwind_on_malloc=0 ;;
esac

rm -rf "$out"
mkdir -p "$out/corpus" "$out/crashes"
cp -p "$seeds"/* "$out/corpus/" 2>/dev/null

# The regression inputs first: each must run clean.
regress_status=0
shopt -s nullglob
reg=("$regress"/*)
if [ ${#reg[@]} -gt 0 ]; then
        "$exe" -runs=1 "${reg[@]}" >"$out/regress.log" 2>&1 || regress_status=$?
fi

# Fork mode: a crash is recorded (crashes/) and fuzzing goes on, so one
# known finding does not hide the others.
"$exe" -fork=1 -ignore_crashes=1 -ignore_timeouts=1 -ignore_ooms=1 \
        -max_total_time="$secs" -timeout=30 -rss_limit_mb=4096 -max_len=65536 \
        -artifact_prefix="$out/crashes/" "$out/corpus" >"$out/fuzz.log" 2>&1
fuzz_status=$?

# Fork mode's status lines: "#EXECS: cov: N ft: N corp: N exec/s N oom/timeout/crash: a/b/c ..."
execs=$(grep -o '^#[0-9]*: cov' "$out/fuzz.log" | tail -1 | tr -dc '0-9')
crashes=$(find "$out/crashes" -type f | wc -l)
units=$(find "$out/corpus" -type f | wc -l)
cov=$(grep -o 'cov: [0-9]*' "$out/fuzz.log" | tail -1 | cut -d' ' -f2)
printf 'fuzz %-8s %ss: %s executions, %s crashes, corpus %s inputs, coverage %s edges, regressions %s (%s)\n' \
        "$name" "$secs" "${execs:-?}" "$crashes" "$units" "${cov:-?}" "${#reg[@]}" \
        "$([ $regress_status -eq 0 ] && echo clean || echo FAILED)"
if [ $regress_status -ne 0 ]; then
        tail -40 "$out/regress.log"
        exit 1
fi
if [ $fuzz_status -ne 0 ] || [ "$crashes" -gt 0 ]; then
        grep -A30 -m3 'ERROR\|invariant broken\|deadly signal\|timeout after' "$out/fuzz.log" | head -80
        ls -l "$out/crashes"
        exit 1
fi
exit 0
