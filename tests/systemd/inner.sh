#!/bin/bash
# Runs inside the booted container (tests/systemd/test_nspawn.sh) as the
# oneshot unit brdfd-test.service, as root, under a real systemd 252.
# Installs what `meson install` produced (bound at /dest/root), then drives
# the units as an operator would: systemctl, journalctl, brdfctl as a user
# in brdfd-clients and one outside it. Every line of /out/log is "ok ..." or
# "FAIL ..." or context; the number of failures (capped) becomes the
# container's exit status through `systemctl exit` (SuccessAction=exit of a
# oneshot that is part of the boot transaction never ended systemd 252 here;
# FailureAction=exit stays as the fallback if this script dies).
set -u
exec >/out/log 2>&1
export PATH=/usr/sbin:/usr/bin:/sbin:/bin
fails=0
ok() { echo "ok   $*"; }
bad() { echo "FAIL $*"; fails=$((fails + 1)); }
check() { local what=$1; shift; if "$@"; then ok "$what"; else bad "$what"; fi; }
not() { ! "$@"; }
as() { local u=$1; shift; (cd "/home/$u" && setpriv --reuid="$u" --regid="$(id -g "$u")" --init-groups \
        env HOME="/home/$u" BRDFD_SOCKET=/run/brdfd/brdfd.sock "$@"); }
mainpid() { systemctl show -p MainPID --value brdfd.service; }
prop() { systemctl show -p "$1" --value brdfd.service; }
wait_for() { # wait_for SECONDS CMD...: poll CMD every 0.2 s
        local end=$((SECONDS + $1)); shift
        until "$@"; do [ $SECONDS -ge $end ] && return 1; sleep 0.2; done
}
journal() { journalctl -q --no-pager -u brdfd.service -o cat "$@"; }

# --- install, as README "Running under systemd" says -------------------------
# tar, not cp: /lib is a symlink to usr/lib in Debian 12 (merged /usr).
tar -C /dest/root -cf - . | tar -C / -xf - --keep-directory-symlink
systemctl daemon-reload
check "units in /lib/systemd/system" test -f /lib/systemd/system/brdfd.service -a -f /lib/systemd/system/brdfd.socket
check "sysusers file in /usr/lib/sysusers.d" test -f /usr/lib/sysusers.d/brdfd.conf
check "brdfd in /usr/sbin, brdfctl in /usr/bin" test -x /usr/sbin/brdfd -a -x /usr/bin/brdfctl
check "man pages installed" test -f /usr/share/man/man8/brdfd.8 -a -f /usr/share/man/man5/brdfd.conf.5
systemd-sysusers
check "systemd-sysusers creates group brdfd-clients" getent group brdfd-clients
useradd -m -G brdfd-clients alice   # brdfd-clients as a supplementary group only
useradd -m bob                      # not in it
useradd -m -G brdfd-clients carol   # may connect; refused by the daemon once allow_users names alice only
mkdir -p /etc/brdfd
# As docs/operations.md says: the daemon's own check admits the group too.
printf 'allow_groups = brdfd-clients\n' >/etc/brdfd/brdfd.conf
chmod 0644 /etc/brdfd/brdfd.conf
systemctl start brdfd.socket
check "brdfd.socket active" systemctl is-active -q brdfd.socket
st=$(stat -c '%a %U %G %F' /run/brdfd/brdfd.sock 2>&1)
check "socket /run/brdfd/brdfd.sock is 660 root:brdfd-clients ($st)" test "$st" = "660 root brdfd-clients socket"
check "service not running before the first connection" test "$(prop ActiveState)" = inactive

# --- activation and access ----------------------------------------------------
out=$(as alice brdfctl health 2>&1); rc=$?
check "alice (supplementary brdfd-clients) health exit 0 ($rc: $out)" test $rc = 0
check "first connection activated brdfd.service" test "$(prop ActiveState)" = active
journalctl -q --no-pager -u brdfd.service >/out/journal-start.txt 2>&1
st=$(stat -c '%a %U %G %F' /run/brdfd/brdfd.sock 2>&1)
check "the running service left the socket 660 root:brdfd-clients ($st)" test "$st" = "660 root brdfd-clients socket"
out=$(as bob brdfctl health 2>&1); rc=$?
check "bob (not in brdfd-clients) refused by the socket's mode: exit 3 ($rc: $out)" \
        sh -c "test $rc = 3 && echo '$out' | grep -q 'ermission denied'"
out=$(as alice brdfctl demo --out demo.exr --png demo.png 2>&1); rc=$?
check "alice renders the demo through the activated socket ($rc: $out)" test $rc = 0
magic=$(od -An -tx1 -N4 /home/alice/demo-blinn-ndf.exr 2>/dev/null | tr -d ' ')
check "demo-blinn-ndf.exr is an OpenEXR file (magic $magic)" test "$magic" = 762f3101
check "the demo's labelled contact sheet demo-sheet.png was written" test -s /home/alice/demo-sheet.png
cp /home/alice/demo-sheet.png /out/demo.png 2>/dev/null

# --- identity and sandbox -----------------------------------------------------
pid=$(mainpid)
[ "$pid" != 0 ] || { bad "no main process: the sandbox checks cannot run"; pid=1; }
uid=$(awk '/^Uid:/ {print $2}' "/proc/$pid/status")
gid=$(awk '/^Gid:/ {print $2}' "/proc/$pid/status")
check "daemon runs as a dynamic uid ($uid, 61184..65519)" test "$uid" -ge 61184 -a "$uid" -le 65519
check "seccomp filter active (Seccomp: 2)" grep -q '^Seccomp:[[:space:]]*2' "/proc/$pid/status"
check "MemoryDenyWriteExecute=yes" test "$(prop MemoryDenyWriteExecute)" = yes
inside() { nsenter -t "$pid" -m setpriv --reuid="$uid" --regid="$gid" --clear-groups "$@"; }
# Positive control first: the probe itself works (its private /tmp).
check "service can write its private /tmp (PrivateTmp)" inside sh -c 'echo x > /tmp/.probe && rm /tmp/.probe'
for path in /etc/brdfd/x /usr/x /var/lib/x /home/alice/x /x /run/brdfd/x; do
        check "service cannot write $path" not inside sh -c "echo x > $path" 2>/dev/null
done

# --- every request type under SystemCallFilter --------------------------------
femur=/usr/share/brdfd/demo/femur.off
scene() { # scene NAME INTEGRATOR SPP SIZE
        cat >"/home/alice/$1.json" <<EOT
{"version": 1,
 "materials": [{"name": "bone", "model": "blinn-ndf", "n": 32, "kd": [0.6, 0.55, 0.45], "ks": 0.3}],
 "meshes": [{"path": "$femur", "material": "bone", "center": true, "fit": 1.0}],
 "camera": {"eye": [0, 0, 2.5], "look_at": [0, 0, 0], "fov": 40, "width": $4, "height": $4},
 "lights": [{"type": "directional", "direction": [0.3, -0.5, -0.8], "intensity": 3.0}],
 "integrator": {"name": "$2", "spp": $3}}
EOT
        chown alice "/home/alice/$1.json"
}
scene small-direct direct 4 96
scene small-path path 4 96
scene long path 4096 512
sid=$(as alice brdfctl upload small-direct.json 2>&1); rc=$?
check "upload ($rc: $sid)" test $rc = 0 -a ${#sid} -ge 32
out=$(as alice brdfctl render small-direct.json --out d.exr 2>&1); rc=$?
check "render, direct integrator ($rc: $out)" test $rc = 0
out=$(as alice brdfctl render small-path.json --out p.exr 2>&1); rc=$?
check "render, path integrator ($rc: $out)" test $rc = 0
out=$(as alice brdfctl compare small-direct.json --a exact:exact --b cs16:exact 2>&1); rc=$?
check "compare ($rc: $out)" test $rc = 0
out=$(as alice brdfctl --json stats 2>&1); rc=$?
check "stats ($rc)" test $rc = 0
out=$(as alice brdfctl --json models 2>&1); rc=$?
check "models ($rc)" test $rc = 0
out=$(as alice /dest/brdfd-drop "$sid" 2>&1); rc=$?
check "DropScene ($rc: $out)" test $rc = 0
# SIGINT once the render runs on the daemon (a fixed 3 s once caught
# brdfctl before its request: no cancelled render reached the journal).
as alice brdfctl --no-progress render long.json --out long.exr >/out/sigint.txt 2>&1 &
bg=$!
wait_for 20 sh -c "cd /home/alice && setpriv --reuid=alice --regid=\$(id -g alice) --init-groups brdfctl --json stats | grep -q '\"active_renders\": *1'"
pkill -INT -u alice -x brdfctl
wait $bg; rc=$?; out=$(cat /out/sigint.txt)
check "render cancelled by SIGINT: exit 130 ($rc: $out)" test $rc = 130
out=$(as alice brdfctl cancel 12345 2>&1); rc=$?
check "Cancel of an unknown request answered: exit 1 ($rc: $out)" test $rc = 1
check "daemon survived every request: same MainPID $pid" test "$(mainpid)" = "$pid" -a "$pid" != 1
check "no restart (NRestarts=0)" test "$(prop NRestarts)" = 0
check "no SIGSYS in the journal" not sh -c "journalctl -q --no-pager -o cat | grep -Eq 'SIGSYS|Bad system call'"

# --- the audit trail as journal entries (docs/operations.md "Audit trail") ----
# A refused peer first: carol passes the socket's mode (brdfd-clients) but
# not the daemon's allow-list once it names alice only.
printf 'allow_users = alice\n' >/etc/brdfd/brdfd.conf
systemctl reload brdfd.service
carol_refused() { ! as carol brdfctl health >/dev/null 2>&1; }
check "carol refused by the daemon after the reload to allow_users = alice" wait_for 20 carol_refused
journalctl --sync 2>/dev/null || true
# The entries of one match (fields ANDed), in journalctl's export format.
audit() { journalctl -q --no-pager -o export "$@" 2>/dev/null; }
entries() { audit "$@" | grep -c '^__CURSOR='; }
field() { # field NAME MATCH...: NAME's value in the last entry matching
        local name=$1; shift
        audit "$@" | awk -v k="$name=" 'index($0, k) == 1 { v = substr($0, length(k) + 1) } END { print v }'
}
UPLOAD=2fb5cb3b7d194270a52a4a055d1145fe RENDER=fe076b80633d45979c4f4ee4db66d317
COMPARE=b8caddfb1e57482081db7c75762d2f0b DROP=03e55c1af0e74bd8853a20402317196e
CANCEL=6a4796a40bea4a7b9b4ea15f81a72fdc REFUSED=509b26355bfc4ac581e67978874bbde7
aid=$(id -u alice) cid=$(id -u carol)
m="MESSAGE_ID=$UPLOAD BRDFD_SCENE_ID=$sid BRDFD_RESULT=ok BRDFD_PEER_UID=$aid"
n=$(entries $m)
check "journal: alice's upload of $sid (MESSAGE_ID=$UPLOAD, result ok): $n entries" test "$n" -ge 1
# BRDFD_PEER_COMM is empty here: ProtectProc=invisible hides alice's
# /proc/<pid>/comm from the daemon (docs/operations.md "Fields").
check "journal: the upload entry has an empty BRDFD_PEER_COMM (ProtectProc=invisible)" \
        sh -c "journalctl -q --no-pager -o export $m | grep -qx 'BRDFD_PEER_COMM='"
for kv in BRDFD_EVENT=upload BRDFD_REQUEST=upload "BRDFD_PEER_GID=$(id -g alice)" \
        SYSLOG_IDENTIFIER=brdfd PRIORITY=6 _SYSTEMD_UNIT=brdfd.service; do
        v=$(field "${kv%%=*}" $m)
        check "journal: the upload entry has $kv (got '$v')" test "$v" = "${kv#*=}"
done
for k in BRDFD_PEER_PID BRDFD_USEC BRDFD_CONN BRDFD_REQUEST_ID; do
        v=$(field $k $m)
        check "journal: the upload entry's $k is a number ('$v')" sh -c "echo '$v' | grep -Eq '^[0-9]+\$'"
done
check "journal: the upload names no file (no path, no scene file name)" \
        not sh -c "journalctl -q --no-pager -o export MESSAGE_ID=$UPLOAD | grep -Eq 'femur|small-direct|\.json|/home'"
n=$(entries MESSAGE_ID=$RENDER BRDFD_SCENE_ID=$sid BRDFD_RESULT=ok BRDFD_PEER_UID=$aid)
check "journal: alice's render of $sid (MESSAGE_ID=$RENDER, result ok): $n entries" test "$n" -ge 1
v=$(field BRDFD_USEC MESSAGE_ID=$RENDER BRDFD_SCENE_ID=$sid BRDFD_RESULT=ok)
check "journal: a render took time (BRDFD_USEC $v > 0)" test "${v:-0}" -gt 0
n=$(entries MESSAGE_ID=$RENDER BRDFD_RESULT=ERROR_CANCELLED BRDFD_PEER_UID=$aid)
check "journal: the render cancelled by SIGINT (ERROR_CANCELLED): $n entries" test "$n" -ge 1
# demo, small-direct, small-path and the cancelled long render.
n=$(entries BRDFD_EVENT=render) n2=$(entries MESSAGE_ID=$RENDER)
check "journal: BRDFD_EVENT=render selects the render records ($n, by MESSAGE_ID $n2, >= 4)" test "$n" = "$n2" -a "$n" -ge 4
n=$(entries MESSAGE_ID=$COMPARE BRDFD_EVENT=compare BRDFD_SCENE_ID=$sid BRDFD_RESULT=ok)
check "journal: the compare of $sid: $n entries" test "$n" -ge 1
n=$(entries MESSAGE_ID=$DROP BRDFD_EVENT=drop BRDFD_SCENE_ID=$sid BRDFD_RESULT=ok BRDFD_PEER_UID=$aid)
check "journal: the DropScene of $sid: $n entries" test "$n" = 1
n=$(entries MESSAGE_ID=$CANCEL BRDFD_EVENT=cancel BRDFD_REQUEST_ID=12345 BRDFD_RESULT=not_found)
check "journal: the Cancel of unknown request 12345 (not_found): $n entries" test "$n" = 1
m="MESSAGE_ID=$REFUSED BRDFD_PEER_UID=$cid"
n=$(entries $m) n2=$(entries BRDFD_EVENT=peer_refused)
check "journal: carol refused once (MESSAGE_ID=$REFUSED: $n; BRDFD_EVENT=peer_refused: $n2)" test "$n" = 1 -a "$n2" = 1
for kv in BRDFD_REASON=allow_users BRDFD_RESULT=ERROR_PERMISSION BRDFD_CONN=0 "BRDFD_PEER_GID=$(id -g carol)" \
        BRDFD_PEER_COMM= SYSLOG_IDENTIFIER=brdfd; do
        v=$(field "${kv%%=*}" $m)
        check "journal: the refusal has $kv (got '$v')" test "$v" = "${kv#*=}"
done
v=$(field BRDFD_PEER_PID $m)
check "journal: the refusal names carol's pid ('$v')" sh -c "echo '$v' | grep -Eq '^[1-9][0-9]*\$'"
check "journal: no audit line on stderr under systemd (the entries replace it)" \
        not sh -c "journalctl -q --no-pager -u brdfd -o cat | grep -q 'brdfd\[audit\]'"
printf 'allow_groups = brdfd-clients\n' >/etc/brdfd/brdfd.conf
systemctl reload brdfd.service

# --- reload -------------------------------------------------------------------
printf "allow_groups = brdfd-clients\\nmax_spp = 77\\n" >/etc/brdfd/brdfd.conf
chmod 0644 /etc/brdfd/brdfd.conf
systemctl reload brdfd.service
check "systemctl reload applies max_spp = 77" wait_for 10 sh -c \
        "cd /home/alice && setpriv --reuid=alice --regid=\$(id -g alice) --init-groups brdfctl --json models | grep -q '\"max_spp\": *77'"
printf "allow_groups = brdfd-clients\\nmax_spp = banana\\n" >/etc/brdfd/brdfd.conf
systemctl reload brdfd.service
check "a broken file is logged naming the key" wait_for 10 sh -c "journalctl -q -u brdfd -o cat | grep 'reload' | grep -q max_spp"
out=$(as alice brdfctl --json models 2>&1)
check "a broken file keeps the old configuration (max_spp still 77)" grep -q '"max_spp": *77' <<<"$out"
check "reload kept the same process" test "$(mainpid)" = "$pid"

# --- journal priorities -------------------------------------------------------
check "journalctl -p err has the broken reload" sh -c "journalctl -q -u brdfd -p err -o cat | grep -q max_spp"
check "journalctl -p err does not have the ready line" sh -c "! journalctl -q -u brdfd -p err -o cat | grep -q ready"
check "journalctl -p notice has the ready line" sh -c "journalctl -q -u brdfd -p notice -o cat | grep -q ready"
check "journalctl -p notice does not have info lines" sh -c "! journalctl -q -u brdfd -p notice -o cat | grep -q 'embree'"

# --- stop during a long render drains -----------------------------------------
printf 'allow_groups = brdfd-clients\ndrain_grace_ms = 3000\n' >/etc/brdfd/brdfd.conf
systemctl reload brdfd.service
(as alice brdfctl --no-progress render long.json --out long2.exr >/out/long-render.txt 2>&1; echo "exit $?" >>/out/long-render.txt) &
bg=$!
running=no
wait_for 20 sh -c "cd /home/alice && setpriv --reuid=alice --regid=\$(id -g alice) --init-groups brdfctl --json stats | grep -q '\"active_renders\": *1'" && running=yes
check "long render running" test $running = yes
t0=$(date +%s%N)
systemctl stop brdfd.service
t1=$(date +%s%N)
ms=$(((t1 - t0) / 1000000))
wait $bg
check "stop during a render drained within drain_grace_ms + 5 s ($ms ms) and before TimeoutStopSec" \
        test $running = yes -a $ms -ge 2500 -a $ms -lt 8000
check "stop result success ($(prop Result))" test "$(prop Result)" = success
check "the render got a reason ($(tr '\n' ' ' </out/long-render.txt))" grep -qi 'shutting down\|draining' /out/long-render.txt
check "journal shows the drain" sh -c "journalctl -q -u brdfd -o cat | grep -q draining"

# --- Modbus and the unit's IP firewall ----------------------------------------
printf 'allow_groups = brdfd-clients\nmodbus_enabled = true\nmodbus_listen = 0.0.0.0:1502\n' >/etc/brdfd/brdfd.conf
ip addr add 192.0.2.10/32 dev lo
systemctl start brdfd.service
check "brdfd listening on 0.0.0.0:1502" wait_for 10 sh -c "ss -Hltn 'sport = :1502' | grep -q 0.0.0.0:1502"
out=$(mbpoll -m tcp -a 1 -t 3 -r 1 -c 1 -1 -o 2 127.0.0.1 -p 1502 2>&1); rc_lo=$?
check "Modbus reachable on 127.0.0.1 ($rc_lo)" test $rc_lo = 0
out=$(mbpoll -m tcp -a 1 -t 3 -r 1 -c 1 -1 -o 2 192.0.2.10 -p 1502 2>&1); rc=$?
# Only meaningful while the same listener answers on loopback.
check "Modbus from 192.0.2.10 blocked by IPAddressDeny ($rc; loopback $rc_lo)" test $rc != 0 -a $rc_lo = 0

# --- watchdog -----------------------------------------------------------------
# WatchdogSec=30s in the unit; a drop-in shortens it so the test takes
# seconds (TimeoutAbortSec: a stopped process cannot act on SIGABRT, so
# systemd's SIGKILL after it ends the wait).
mkdir -p /etc/systemd/system/brdfd.service.d
printf '[Service]\nWatchdogSec=3s\nTimeoutAbortSec=2s\n' >/etc/systemd/system/brdfd.service.d/test-watchdog.conf
systemctl daemon-reload
systemctl restart brdfd.service
pid=$(mainpid)
as alice brdfctl health >/dev/null 2>&1
kill -STOP "$pid"
check "a stalled daemon is restarted (new MainPID)" wait_for 40 sh -c \
        "p=\$(systemctl show -p MainPID --value brdfd.service); [ \"\$p\" != 0 ] && [ \"\$p\" != $pid ] && systemctl is-active -q brdfd.service"
check "the journal names the watchdog" sh -c "journalctl -q --no-pager -o cat | grep -qi 'watchdog timeout'"
check "NRestarts >= 1 ($(prop NRestarts))" test "$(prop NRestarts)" -ge 1
out=$(as alice brdfctl health 2>&1); rc=$?
check "the restarted daemon serves ($rc: $out)" test $rc = 0
rm /etc/systemd/system/brdfd.service.d/test-watchdog.conf
systemctl daemon-reload

# --- exposure, measured in the booted system ----------------------------------
systemd-analyze security brdfd.service >/out/security.txt 2>&1
level=$(sed -n 's/.*Overall exposure level for brdfd.service: \([0-9.]*\).*/\1/p' /out/security.txt)
echo "exposure (booted): ${level:-?}"
check "systemd-analyze security in the booted container: exposure ${level:-?} <= 1.5" \
        awk -v l="${level:-99}" 'BEGIN { exit !(l <= 1.5) }'

journalctl -q --no-pager -u brdfd.service >/out/journal.txt 2>&1
echo "$fails failure(s)"
[ $fails -gt 100 ] && fails=100
systemctl --no-block exit "$fails"
exit 0
