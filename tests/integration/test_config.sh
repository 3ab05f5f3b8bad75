#!/usr/bin/env bash
# brdfd configuration: the example file documents exactly the defaults, and
# bad files/overrides are rejected with an error naming file, line and key.
# Usage: test_config.sh PATH/TO/brdfd PATH/TO/brdfd.conf.example
set -u
brdfd=$1
example=$2
fail=0
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

check() { # description, command...
        local what=$1; shift
        if "$@"; then echo "ok: $what"; else echo "FAIL: $what"; fail=1; fi
}

"$brdfd" --config /dev/null --print-config > "$tmp/defaults" 2>&1
"$brdfd" --config "$example" --print-config > "$tmp/example" 2>&1
check "example config parses" test -s "$tmp/example"
check "example config lists exactly the defaults" diff -u "$tmp/defaults" "$tmp/example"
# Every key the daemon knows is in the example.
keys_ok=1
while IFS=' =' read -r key _; do
        grep -q "^$key *=" "$example" || { echo "missing from example: $key"; keys_ok=0; }
done < "$tmp/defaults"
check "every key documented in the example" test $keys_ok = 1

expect_err() { # description, expected text, config text, extra args...
        local what=$1 want=$2 text=$3; shift 3
        printf '%s\n' "$text" > "$tmp/bad.conf"
        local out rc
        out=$("$brdfd" --config "$tmp/bad.conf" --print-config "$@" 2>&1); rc=$?
        if [ $rc -ne 0 ] && grep -qF -- "$want" <<< "$out"; then
                echo "ok: $what: $out"
        else
                echo "FAIL: $what: rc=$rc out=$out (wanted \"$want\")"; fail=1
        fi
}
expect_err "unknown key" "bad.conf:2: no_such_key: unknown key" $'# comment\nno_such_key = 1'
expect_err "out of range" "bad.conf:1: max_spp: must be 1..1048576, got 0" "max_spp = 0"
expect_err "negative" "max_width: not a non-negative number" "max_width = -4"
expect_err "not a number" "workers: not a non-negative number" "workers = many"
expect_err "bad bool" "modbus_enabled: must be true or false" "modbus_enabled = maybe"
expect_err "bad level" "log_level: must be err" "log_level = loud"
expect_err "bad modbus_listen" 'modbus_listen: expected HOST:PORT, got "garbage"' "modbus_listen = garbage"
expect_err "modbus_listen not numeric" 'modbus_listen: "localhost" is not a numeric IPv4 address' "modbus_listen = localhost:1502"
expect_err "modbus rate" "modbus_max_requests_per_s: must be 1..1000, got 0" "modbus_max_requests_per_s = 0"
expect_err "bad octal" "socket_mode: not an octal number" "socket_mode = 0999"
expect_err "relative socket" "socket_path: must be absolute" "socket_path = rel.sock"
expect_err "unknown user" "allow_users: unknown user" "allow_users = no-such-user-xyz"
expect_err "unknown evaluator" "default_evaluator: unknown" "default_evaluator = fast"
expect_err "chunk vs frame" "max_chunk_elements" $'max_frame_bytes = 65536\nimage_chunk_bytes = 16384\nmax_output_bytes = 262144'
expect_err "override names the command line" "command line: max_spp" "" -o max_spp=0
expect_err "missing --config file" "No such file" "" --config "$tmp/none.conf"

out=$("$brdfd" --config "$example" -o max_spp=77 --print-config | grep '^max_spp')
check "override wins over the file ($out)" test "$out" = "max_spp = 77"
check "--help" bash -c "'$brdfd' --help > /dev/null"
check "--version" bash -c "'$brdfd' --version | grep -q 'protocol 1'"
# Journal-friendly levels: with JOURNAL_STREAM naming our stderr, lines
# start with <N>; without it, with brdfd[level].
"$brdfd" --config /dev/null --socket /nonexistent-dir/x.sock 2> "$tmp/plain.log"
js=$(stat -c '%d:%i' "$tmp/journal.log" 2>/dev/null || { : > "$tmp/journal.log"; stat -c '%d:%i' "$tmp/journal.log"; })
JOURNAL_STREAM=$js "$brdfd" --config /dev/null --socket /nonexistent-dir/x.sock 2>> "$tmp/journal.log"
check "plain stderr: brdfd[err] prefix" grep -q '^brdfd\[err\]: socket_path' "$tmp/plain.log"
check "journal stderr: <3> prefix" grep -q '^<3>socket_path' "$tmp/journal.log"
exit $fail
