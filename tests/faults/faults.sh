#!/bin/bash
# Faults end to end through brdfctl (issue 8).
#   faults.sh BRDFD BRDFCTL DATA_DIR [PART...]
# PARTs (default all): daemon  SIGKILL mid-render, stale socket, restart
#                      disk    unwritable output paths, full disk (tmpfs)
#                      meshes  broken mesh files and JSON numbers
# Exit 0 all passed, 1 a check failed, 77 (skip) only when the one part
# asked for cannot run (e.g. `disk` where mount is not permitted).
# Every wait polls the daemon (brdfctl health/stats) with a bound.
# FAULTS_WRAPPER (e.g. a valgrind command line, scripts/valgrind.sh) is put
# in front of every brdfd and brdfctl run; the script itself and the system
# tools are not wrapped.
set -u
brdfd=$1 brdfctl=$2 data=$3
shift 3
parts=${*:-daemon disk meshes}
# shellcheck disable=SC2206
wrap=(${FAULTS_WRAPPER:-})

work=$(mktemp -d /tmp/brdfd-faults-XXXXXX)
sock=$work/brdfd.sock
conf=$work/brdfd.conf
log=$work/brdfd.log
pid=
failures=0
skipped=0

cleanup() {
        [ -n "$pid" ] && kill -9 "$pid" 2>/dev/null && wait "$pid" 2>/dev/null
        mountpoint -q "$work/small" 2>/dev/null && umount "$work/small"
        rm -rf "$work"
}
trap cleanup EXIT

fail() {
        echo "FAIL: $*" >&2
        failures=$((failures + 1))
}
ok() { echo "ok: $*" >&2; }

ctl() { "${wrap[@]}" "$brdfctl" --socket "$sock" --no-progress "$@"; }

cat >"$conf" <<EOF
workers = 1
render_threads = 2
read_timeout_ms = 5000
EOF

start_daemon() {
        "${wrap[@]}" "$brdfd" --socket "$sock" --config "$conf" 2>>"$log" &
        pid=$!
        # Ready when it answers health; at most 120 s (ASan or valgrind,
        # loaded CPUs).
        for _ in $(seq 1200); do
                ctl health >/dev/null 2>&1 && return 0
                kill -0 "$pid" 2>/dev/null || { fail "daemon exited at start"; tail "$log" >&2; return 1; }
                sleep 0.1
        done
        fail "daemon not ready in 120 s"
        return 1
}

# active_renders from `brdfctl --json stats`.
active_renders() {
        ctl --json stats 2>/dev/null | python3 -c '
import json, sys
d = json.load(sys.stdin)
s = d.get("stats", d)
print(s.get("active_renders", 0))' 2>/dev/null || echo 0
}

scene() { # scene FILE WIDTH HEIGHT SPP INTEGRATOR [FORMAT COMPRESSION]
        cat >"$1" <<EOF
{"version": 1,
 "materials": [{"model": "blinn", "n": 40, "kd": [0.5, 0.4, 0.3], "ks": 0.4}],
 "spheres": [{"center": [0, 0, 0], "radius": 1}, {"center": [1.5, 0, -1], "radius": 0.6}],
 "camera": {"eye": [0, 0.5, 4], "look_at": [0, 0, 0], "width": $2, "height": $3},
 "integrator": {"name": "$5", "spp": $4, "max_depth": 6},
 "output": {"format": "${6:-half}", "compression": "${7:-zip}"}}
EOF
}

exr_ok() { # a complete, readable OpenEXR file (independent reader)
        exrheader "$1" >/dev/null 2>&1
}

finite_image() { # no NaN or Inf in any channel (OpenImageIO's iinfo)
        iinfo --stats "$1" 2>/dev/null | awk '/NanCount|InfCount/ { n++; for (i = 3; i <= NF; i++) if ($i != 0) bad = 1 }
                END { exit (bad || n < 2) }'
}

# Broken inputs whose failure is a recorded, still open finding in another
# module (docs/reliability-findings.md): reported, not counted, and
# announced when they start passing.
known_open=" "   # none open: absurd-counts.off fixed in e23e3fd (findings #4)

# ---- daemon killed, restarted ----------------------------------------------
part_daemon() {
        local out=$work/out rc errf=$work/err md5a md5b
        mkdir -p "$out"
        scene "$work/small.json" 32 24 2 direct
        scene "$work/long.json" 640 480 2048 path
        start_daemon || return
        ctl render "$work/small.json" --out "$out/img.exr" 2>"$errf" || fail "first render: $(cat "$errf")"
        exr_ok "$out/img.exr" && finite_image "$out/img.exr" || fail "first image unreadable or not finite"
        md5a=$(md5sum <"$out/img.exr")

        # A long render over the same output file, then SIGKILL the daemon.
        ctl render "$work/long.json" --out "$out/img.exr" 2>"$errf" &
        local cpid=$! started=0
        for _ in $(seq 600); do
                [ "$(active_renders)" -ge 1 ] && { started=1; break; }
                sleep 0.1
        done
        [ $started = 1 ] || fail "long render never started"
        kill -9 "$pid"
        wait "$pid" 2>/dev/null
        pid=
        wait $cpid
        rc=$?
        [ $rc -ne 0 ] || fail "brdfctl succeeded although the daemon was killed"
        grep -qi "daemon\|connection\|reset\|closed" "$errf" ||
                fail "no clear error from brdfctl (exit $rc): $(cat "$errf")"
        ok "daemon SIGKILLed mid-render: brdfctl exit $rc: $(head -c 200 "$errf")"
        md5b=$(md5sum <"$out/img.exr")
        [ "$md5a" = "$md5b" ] && exr_ok "$out/img.exr" || fail "previous output damaged"
        [ "$(ls -A "$out" | wc -l)" -eq 1 ] || fail "leftovers in the output dir: $(ls -A "$out")"
        ok "previous output intact, no temporary files left"

        # The socket file is stale now: clients get a clear error...
        [ -S "$sock" ] && ok "stale socket file left by SIGKILL" || ok "no socket file left"
        ctl health 2>"$errf"
        rc=$?
        [ $rc -eq 3 ] || fail "health against a dead daemon: exit $rc (want 3 unreachable)"
        [ -s "$errf" ] || fail "no message against a dead daemon"
        ok "dead daemon: brdfctl exit $rc: $(head -c 200 "$errf")"
        # ...and a restarted daemon takes the path over.
        start_daemon || return
        ctl render "$work/small.json" --out "$out/img2.exr" 2>"$errf" || fail "render after restart: $(cat "$errf")"
        exr_ok "$out/img2.exr" || fail "image after restart unreadable"
        ok "restarted on the stale socket path, renders again"

        # A second daemon on a live socket must refuse, not steal it.
        "${wrap[@]}" "$brdfd" --socket "$sock" --config "$conf" 2>"$errf" &
        local p2=$! gone=0
        for _ in $(seq 300); do
                kill -0 $p2 2>/dev/null || { gone=1; break; }
                sleep 0.1
        done
        if [ $gone = 1 ]; then
                wait $p2
                rc=$?
                [ $rc -ne 0 ] || fail "second daemon on a live socket exited 0"
                ctl health >/dev/null 2>&1 || fail "first daemon lost its socket to the second"
                ok "second daemon on the live socket refused (exit $rc)"
        else
                kill -9 $p2
                wait $p2 2>/dev/null
                fail "second daemon on a live socket kept running"
        fi
        kill -TERM "$pid"
        wait "$pid"
        rc=$?
        pid=
        [ $rc -eq 0 ] || fail "daemon exit status $rc after SIGTERM"
}

# ---- unwritable output, full disk ------------------------------------------
part_disk() {
        local errf=$work/err rc md5a
        scene "$work/small.json" 16 16 1 direct
        # 256 x 256, float, no compression: about 800 KB, more than the tmpfs.
        scene "$work/big.json" 256 256 1 direct float none
        start_daemon || return
        : >"$work/afile"
        for bad in "$work/no/such/dir/x.exr" "$work/afile/x.exr" "$work" "/proc/version"; do
                ctl render "$work/small.json" --out "$bad" 2>"$errf"
                rc=$?
                [ $rc -eq 6 ] || fail "output $bad: exit $rc (want 6 output not written)"
                grep -q -- "$(basename "$bad")" "$errf" || fail "output $bad: message does not name it: $(cat "$errf")"
                ok "unwritable $bad: exit $rc: $(head -c 160 "$errf")"
        done
        mkdir -p "$work/small"
        if ! mount -t tmpfs -o size=64k tmpfs "$work/small" 2>/dev/null; then
                echo "SKIP: cannot mount a tmpfs (not root or no CAP_SYS_ADMIN): full disk not tested" >&2
                skipped=1
                return
        fi
        ctl render "$work/small.json" --out "$work/small/img.exr" 2>"$errf" || fail "small image on tmpfs: $(cat "$errf")"
        md5a=$(md5sum <"$work/small/img.exr")
        ctl render "$work/big.json" --out "$work/small/img.exr" 2>"$errf"
        rc=$?
        [ $rc -eq 6 ] || fail "full disk: exit $rc (want 6)"
        grep -qi "space\|ENOSPC" "$errf" || fail "full disk: message does not say so: $(cat "$errf")"
        ok "full disk: exit $rc: $(head -c 160 "$errf")"
        [ "$(md5sum <"$work/small/img.exr")" = "$md5a" ] && exr_ok "$work/small/img.exr" ||
                fail "full disk damaged the previous file"
        [ "$(ls -A "$work/small" | wc -l)" -eq 1 ] || fail "leftovers on the full disk: $(ls -A "$work/small")"
        ok "previous file intact, no partial file left on the full disk"

        # All or nothing (issue 13.6): the EXR's disk has room, the PNG's is
        # full. The PNG fails when it is written (after the checks before
        # the render passed), and the old EXR must still be the old one.
        ctl render "$work/small.json" --out "$work/keep.exr" 2>"$errf" || fail "keep.exr: $(cat "$errf")"
        md5a=$(md5sum <"$work/keep.exr")
        rm -f "$work/small/img.exr"
        dd if=/dev/zero of="$work/small/filler" bs=4k 2>/dev/null
        ctl render "$work/big.json" --out "$work/keep.exr" --png "$work/small/p.png" 2>"$errf"
        rc=$?
        [ $rc -eq 6 ] || fail "PNG on a full disk: exit $rc (want 6)"
        grep -q "p.png" "$errf" && grep -qi "space" "$errf" || fail "PNG on a full disk: message $(cat "$errf")"
        [ "$(md5sum <"$work/keep.exr")" = "$md5a" ] || fail "PNG on a full disk: the EXR was replaced anyway"
        [ "$(ls -A "$work/small")" = filler ] || fail "leftovers on the full disk: $(ls -A "$work/small")"
        ls -A "$work" | grep -q '^\.brdfctl-' && fail "temporary EXR left: $(ls -A "$work")"
        ok "PNG on a full disk: exit $rc, the old EXR intact: $(head -c 160 "$errf")"
        umount "$work/small"
}

# ---- broken meshes ---------------------------------------------------------
part_meshes() {
        local errf=$work/err rc n=0
        start_daemon || return
        for m in "$data"/*.obj "$data"/*.stl "$data"/*.off "$data"/*.ply; do
                local b
                b=$(basename "$m")
                cp "$m" "$work/$b"
                cat >"$work/mesh.json" <<EOF
{"version": 1, "meshes": [{"path": "$b"}], "camera": {"eye": [0, 0, 3], "width": 8, "height": 8}}
EOF
                rm -f "$work/m.exr"
                timeout 300 "${wrap[@]}" "$brdfctl" --socket "$sock" --no-progress render "$work/mesh.json" \
                        --out "$work/m.exr" 2>"$errf"
                rc=$?
                n=$((n + 1))
                local verdict=""
                # 4: bad scene or mesh file (client side); 1: the daemon refused it.
                if [ $rc -eq 0 ]; then
                        # Accepted: only fine if the client repaired it and
                        # the image is complete and finite.
                        if exr_ok "$work/m.exr" && finite_image "$work/m.exr"; then
                                ok "$b: accepted (repaired by the client), image finite"
                        else
                                verdict="accepted and the image is broken or not finite"
                        fi
                elif grep -q "Sanitizer\|runtime error" "$errf"; then
                        # ASan's exit code is 1 too: a sanitizer report is
                        # never an acceptable answer.
                        verdict="sanitizer report: $(grep -m1 "Sanitizer\|runtime error" "$errf")"
                elif [ $rc -ne 4 ] && [ $rc -ne 1 ]; then
                        verdict="exit $rc (want 4 or 1): $(head -c 300 "$errf")"
                elif ! grep -q -- "$b\|meshes\[0\]\|empty\|triangles" "$errf"; then
                        verdict="message names neither the file nor the mesh: $(cat "$errf")"
                elif [ -e "$work/m.exr" ]; then
                        verdict="failed but an output file was written"
                else
                        ok "$b: exit $rc: $(head -c 200 "$errf" | tr '\n' ' ')"
                fi
                if [ -n "$verdict" ]; then
                        case $known_open in
                        *" $b "*) echo "KNOWN OPEN: $b: $verdict" >&2 ;;
                        *) fail "$b: $verdict" ;;
                        esac
                else
                        case $known_open in
                        *" $b "*) echo "NOTE: $b passes now: its finding is fixed, drop it from known_open" >&2 ;;
                        esac
                fi
                kill -0 "$pid" 2>/dev/null || { fail "$b: the daemon died"; return; }
        done
        # Numbers JSON cannot hold finitely, and a NaN literal.
        for body in '"spheres": [{"center": [0, 0, 0], "radius": 1e999}]' \
                '"spheres": [{"center": [1e400, 0, 0], "radius": 1}]' \
                '"spheres": [{"center": [NaN, 0, 0], "radius": 1}]' \
                '"spheres": [{"center": [0, 0, 0], "radius": -1}]' \
                '"spheres": [{"center": [0, 0, 0], "radius": 1}], "camera": {"width": 4000000000}'; do
                echo "{\"version\": 1, $body}" >"$work/num.json"
                ctl render "$work/num.json" --out "$work/m.exr" 2>"$errf"
                rc=$?
                n=$((n + 1))
                [ $rc -eq 4 ] || fail "JSON {$body}: exit $rc (want 4)"
                grep -q "num.json" "$errf" || fail "JSON {$body}: message does not name the file: $(cat "$errf")"
                ok "JSON $body: exit $rc: $(head -c 160 "$errf" | tr '\n' ' ')"
        done
        ctl health >/dev/null || fail "daemon unhealthy after the bad inputs"
        echo "meshes: $n bad inputs tried" >&2
}

for p in $parts; do
        echo "== $p" >&2
        "part_$p"
        if [ -n "$pid" ]; then
                kill -TERM "$pid"
                wait "$pid"
                rc=$?
                pid=
                # Under valgrind a memcheck error or leak makes this 1.
                [ $rc -eq 0 ] || fail "daemon exit status $rc after SIGTERM ($p)"
        fi
done
echo "faults.sh: $failures failures" >&2
[ $failures -eq 0 ] || exit 1
[ $skipped -eq 0 ] || [ "$parts" != "disk" ] || exit 77
exit 0
