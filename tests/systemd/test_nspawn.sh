#!/usr/bin/env bash
# The systemd units under a real systemd: boots systemd 252 in
# systemd-nspawn on a minimal Debian 12 tree, installs a release build of
# brdfd there (`meson install --destdir`), and runs tests/systemd/inner.sh
# inside as a oneshot unit that ends the container with `systemctl exit
# FAILURES`, so nspawn's exit status is the result. What inner.sh asserts: socket
# activation, access by supplementary group, a demo render, DynamicUser,
# the sandbox (writes refused, seccomp, MemoryDenyWriteExecute) under every
# request type, reload (good and broken file), journal priorities, stop
# during a render, Modbus behind the IP firewall, watchdog restart, the
# audit trail read back from the journal (journalctl MESSAGE_ID=... and
# BRDFD_EVENT=...), and `systemd-analyze security` in the booted system.
#
# The tree is made once by debootstrap (about 65 s on a quiet machine, 6 min
# on a loaded one; 300 MB) under $BRDFD_NSPAWN_CACHE (default
# /var/cache/brdfd-test), named by a hash of its package list, so a changed
# list makes a new one; --volatile=overlay keeps it clean between runs.
# usage: test_nspawn.sh SOURCE_DIR BUILD_DIR      (exit 77: cannot run here)
set -euo pipefail
src=$1 build=$2
skip() { echo "SKIP: $*"; exit 77; }
[ "$(id -u)" = 0 ] || skip "needs root (systemd-nspawn)"
for t in systemd-nspawn debootstrap; do
        command -v $t >/dev/null || skip "$t missing (scripts/install-deps.sh --test installs it)"
done

# Runtime libraries of brdfd and brdfctl (ldd of a release build; libisal2
# for the EXR deflate (ISA-L, not pulled in by the others); the
# test found libmicrohttpd12 missing when metrics came in; libcairo2 and
# fonts-dejavu-core for the demo's contact sheet), mbpoll
# for the firewall check, iproute2 for a second address. VTK's runtime
# (libvtk9.1, brdfctl's volumes) is not here: 18 MB to download, 103 MB
# installed and about 180 packages with its dependencies (HDF5, GDAL,
# OpenMPI, ...), so the release build below is made with
# -Dvolumes=disabled; volumes are tested in tests/client/test_volumes.py.
pkgs=systemd,dbus,libembree3-3,libopenexr-3-1-30,libisal2,libmodbus5,libprotobuf-c1,libjson-c5,libpng16-16,libnettle8,libassimp5,libmicrohttpd12,libdcmtk17,libcairo2,fonts-dejavu-core,mbpoll,iproute2,procps
cache=${BRDFD_NSPAWN_CACHE:-/var/cache/brdfd-test}
tree=$cache/bookworm-$(printf '%s' "$pkgs" | sha256sum | cut -c1-12)
mkdir -p "$cache"
exec 9>"$cache/lock"
flock 9
if [ ! -e "$tree/.complete" ]; then
        mirror=$(sed -n 's/^URIs: *\(http[^ ]*debian\/*\)$/\1/p; s/^deb \(http[^ ]*\) bookworm .*/\1/p' \
                /etc/apt/sources.list /etc/apt/sources.list.d/* 2>/dev/null | grep -v security | head -n 1 ||
                true) # sed exits 2 for a file that is absent (Debian 12 has only debian.sources)
        mirror=${mirror:-http://deb.debian.org/debian}
        echo "building the container tree $tree from $mirror (once)"
        rm -rf "$tree.tmp"
        t0=$SECONDS
        debootstrap --variant=minbase --include="$pkgs" bookworm "$tree.tmp" "$mirror" >"$cache/debootstrap.log" 2>&1 ||
                { tail -20 "$cache/debootstrap.log"; echo "FAIL: debootstrap"; exit 1; }
        rm -rf "$tree"
        mv "$tree.tmp" "$tree"
        touch "$tree/.complete"
        echo "tree built in $((SECONDS - t0)) s"
fi

tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
mkdir -p "$tmp/dest" "$tmp/out"

# A release build, as production runs it (the sanitizer build under test
# is not what the unit starts): only what is installed, plus brdfd-drop.
rel=$build/nspawn-release
if [ ! -f "$rel/build.ninja" ]; then
        env -u CFLAGS -u LDFLAGS meson setup "$rel" "$src" --buildtype=release --prefix=/usr \
                -Dsystemd_unit_dir=/lib/systemd/system -Dvolumes=disabled >"$tmp/setup.log" 2>&1 ||
                { cat "$tmp/setup.log"; echo "FAIL: meson setup"; exit 1; }
fi
# Every target meson install needs (from introspection, so a new installed
# target is not missed), plus the DropScene tool.
mapfile -t targets < <(meson introspect "$rel" --targets | python3 -c '
import json, os, sys
src = os.path.realpath(sys.argv[1])
for t in json.load(sys.stdin):
    if t["installed"]:
        d = os.path.relpath(os.path.dirname(os.path.realpath(t["defined_in"])), src)
        name = t["name"] if d == "." else d + "/" + t["name"]
        # NAME:TYPE, as two targets may share a name (brdfctl-dicom is a
        # static library for the tests and the module brdfctl loads)
        print(name + ":" + t["type"].replace(" ", "_"))' "$src")
echo "release targets: ${targets[*]}"
meson compile -C "$rel" "${targets[@]}" tests/systemd/brdfd-drop >"$tmp/build.log" 2>&1 ||
        { tail -30 "$tmp/build.log"; echo "FAIL: release build"; exit 1; }
meson install -C "$rel" --destdir "$tmp/dest/root" --no-rebuild --quiet >"$tmp/install.log" 2>&1 ||
        { cat "$tmp/install.log"; echo "FAIL: meson install"; exit 1; }
cp "$rel/tests/systemd/brdfd-drop" "$src/tests/systemd/inner.sh" "$tmp/dest/"
cat >"$tmp/dest/brdfd-test.service" <<'EOF'
[Unit]
Description=brdfd under systemd (tests/systemd/inner.sh)
After=multi-user.target
[Service]
Type=oneshot
ExecStart=/dest/inner.sh
TimeoutStartSec=400
FailureAction=exit
EOF

echo "booting systemd in $tree"
set +e
SYSTEMD_NSPAWN_UNIFIED_HIERARCHY=1 timeout 480 systemd-nspawn --quiet --register=no --keep-unit \
        --volatile=overlay --private-network --system-call-filter=bpf --console=pipe \
        -D "$tree" --bind-ro="$tmp/dest:/dest" --bind="$tmp/out:/out" \
        --bind-ro="$tmp/dest/brdfd-test.service:/etc/systemd/system/brdfd-test.service" \
        -b systemd.wants=brdfd-test.service </dev/null >"$tmp/nspawn.log" 2>&1
rc=$?
set -e
cat "$tmp/out/log" 2>/dev/null || echo "(inner.sh wrote no log)"
grep -q '^FAIL' "$tmp/out/log" 2>/dev/null && { echo "--- brdfd's journal at the first connection:"; cat "$tmp/out/journal-start.txt"; } 2>/dev/null
cp "$tmp/nspawn.log" "$tmp/out/" 2>/dev/null
[ -f "$tmp/out/security.txt" ] && grep -i 'exposure' "$tmp/out/security.txt"
if [ -n "${BRDFD_NSPAWN_KEEP:-}" ]; then mkdir -p "$BRDFD_NSPAWN_KEEP" && cp -r "$tmp/out/." "$BRDFD_NSPAWN_KEEP/"; fi
if [ $rc = 124 ]; then
        tail -20 "$tmp/nspawn.log"; echo "FAIL: the container did not finish in 480 s"; exit 1
fi
if ! grep -q '^ok ' "$tmp/out/log" 2>/dev/null; then
        tail -20 "$tmp/nspawn.log"; echo "FAIL: inner.sh did not run (nspawn exit $rc)"; exit 1
fi
echo "container exit status $rc ($(grep -c '^ok ' "$tmp/out/log") ok, $(grep -c '^FAIL' "$tmp/out/log") failed)"
exit $((rc == 0 ? 0 : 1))
