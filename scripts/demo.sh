#!/usr/bin/env bash
# The README's first command: installs what is missing, builds, starts the
# daemon on a private socket, renders the bundled demo (a femur under the
# six models, one view each: EXRs, PNG previews and the labelled contact
# sheet demo-sheet.png), and stops the daemon.
#   scripts/demo.sh [OUTDIR]     (default: out/)
set -euo pipefail
cd "$(dirname "$0")/.."

scripts/install-deps.sh
builddir=${BUILDDIR:-build}
[ -f "$builddir/build.ninja" ] || meson setup "$builddir" -Dbuildtype=release
meson compile -C "$builddir"

outdir=${1:-out}
mkdir -p "$outdir"
brdfd="$builddir/daemon/brdfd"
brdfctl="$builddir/client/brdfctl"
if [ ! -x "$brdfd" ] || [ ! -x "$brdfctl" ]; then
  echo "demo: the daemon and client are not part of this build yet; built the render core only." >&2
  exit 0
fi

rundir=$(mktemp -d)
sock="$rundir/brdfd.sock"
"$brdfd" --socket "$sock" --log-level info &
pid=$!
cleanup() { kill -TERM "$pid" 2>/dev/null || true; wait "$pid" 2>/dev/null || true; rm -rf "$rundir"; }
trap cleanup EXIT

for _ in $(seq 1 100); do [ -S "$sock" ] && break; sleep 0.1; done
[ -S "$sock" ] || { echo "demo: brdfd did not create $sock" >&2; exit 1; }

"$brdfctl" --socket "$sock" demo --out "$outdir/demo.exr" --png "$outdir/demo.png"
echo "demo: wrote $outdir/demo-MODEL.exr and .png for the six models, and the labelled contact sheet $outdir/demo-sheet.png"

# The second demo: structures segmented from a CT volume (client/demo/README).
"$brdfctl" --socket "$sock" render client/demo/liver-structures.json --out "$outdir/liver.exr" \
  --sheet "$outdir/liver-sheet.png"
echo "demo: wrote $outdir/liver-front.exr, -side, -back and the contact sheet $outdir/liver-sheet.png"
