#!/usr/bin/env bash
# The systemd units: `systemd-analyze verify` must be silent (it exits 0 on
# unknown keys and bad values, so any output at all is a failure),
# `systemd-analyze security --offline=yes` must rate brdfd.service at
# MAX_EXPOSURE or lower, and systemd-sysusers must create the client group
# from the sysusers.d file in a scratch root.
#
# usage: test_units.sh SYSTEMD_ANALYZE SERVICE SOCKET SYSUSERS BINARY [MAX_EXPOSURE]
# BINARY replaces ExecStart's program in a scratch copy of the service:
# verify insists the program exists, and the installed path does not exist
# in a build tree.
set -euo pipefail
analyze=$1 service=$2 socket=$3 sysusers=$4 binary=$5 max=${6:-1.5}

tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
fail=0

# verify: the unit names must stay brdfd.* so Requires=brdfd.socket resolves.
sed -E "s|^ExecStart=[^ ]+|ExecStart=$binary|" "$service" >"$tmp/brdfd.service"
cp "$socket" "$tmp/brdfd.socket"
grep -Eq "^ExecStart=$binary( |$)" "$tmp/brdfd.service" || { echo "ExecStart not substituted"; exit 1; }
echo "verify (ExecStart program: $binary)"
if ! out=$(cd "$tmp" && "$analyze" verify --man=no ./brdfd.socket ./brdfd.service 2>&1); then
        echo "systemd-analyze verify failed:"; echo "$out"; fail=1
elif [ -n "$out" ]; then
        echo "systemd-analyze verify printed warnings:"; echo "$out"; fail=1
fi

# security: the score, and every finding above 0, for the log.
out=$(cd "$tmp" && "$analyze" security --offline=yes --no-pager ./brdfd.service 2>&1) || true
score=$(printf '%s\n' "$out" | sed -nE 's/.*Overall exposure level for brdfd\.service: ([0-9]+\.[0-9]+).*/\1/p')
printf '%s\n' "$out" | grep -E '^✗' || true
if [ -z "$score" ]; then
        echo "no exposure level in systemd-analyze security output:"; echo "$out"; fail=1
else
        echo "Overall exposure level: $score (limit $max)"
        awk -v s="$score" -v m="$max" 'BEGIN { exit !(s <= m) }' || { echo "exposure $score > $max"; fail=1; }
fi

# sysusers: the group appears in the scratch root's /etc/group.
mkdir -p "$tmp/root/etc"
if ! out=$(systemd-sysusers --root="$tmp/root" "$sysusers" 2>&1); then
        echo "systemd-sysusers failed:"; echo "$out"; fail=1
elif ! grep -q '^brdfd-clients:x:[0-9]*:' "$tmp/root/etc/group"; then
        echo "sysusers did not create brdfd-clients:"; cat "$tmp/root/etc/group"; fail=1
fi

# The stop time-out against the drain (#12.14): the daemon extends it with
# EXTEND_TIMEOUT_USEC (tests/health/test_daemon_health.py checks the value),
# but without that it must still cover the default drain_grace_ms plus the
# 2 s reply window and the 5 s margin the daemon asks for, and the main
# process must be allowed to notify.
stop=$(sed -nE 's/^TimeoutStopSec=([0-9]+)s$/\1/p' "$service")
if [ -z "$stop" ]; then
        echo "TimeoutStopSec= missing or not in whole seconds"; fail=1
elif grace=$("$binary" --config /dev/null --print-config 2>/dev/null | sed -nE 's/^drain_grace_ms = ([0-9]+)$/\1/p') &&
     [ -n "$grace" ]; then
        need=$(( (grace + 7000 + 999) / 1000 ))
        echo "TimeoutStopSec=${stop}s, default drain needs ${need}s"
        [ "$stop" -ge "$need" ] || { echo "TimeoutStopSec=${stop}s < drain_grace_ms ${grace} ms + 7 s"; fail=1; }
else
        echo "skip: drain_grace_ms default ($binary is not brdfd)"
fi
grep -Eqx 'NotifyAccess=(main|all)' "$service" || { echo "NotifyAccess= does not let the daemon extend its stop time-out"; fail=1; }

# The socket as the service expects it (paths the daemon and docs name).
grep -qx 'ListenStream=/run/brdfd/brdfd.sock' "$socket" || { echo "socket path changed"; fail=1; }
grep -qx 'SocketMode=0660' "$socket" || { echo "socket mode changed"; fail=1; }
exit $fail
