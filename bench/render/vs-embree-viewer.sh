#!/bin/sh
# Rays per second of render-bench's `direct` render against Embree's own
# viewer (Debian embree-tools, /usr/bin/viewer) --benchmark, on the same
# mesh (bunny00.off, 75408 triangles, written out as OBJ by render-bench so
# both trace identical coordinates), view, resolution and thread count, in
# the same run. The two programs alternate ROUNDS times, so a change in the
# machine's load hits both; then both are timed in CPU seconds per frame
# (cpu-per-frame.py), which a loaded machine disturbs much less. Both count
# one primary ray per pixel.
#
# usage: bench/render/vs-embree-viewer.sh [RENDER_BENCH] [ROUNDS] [FRAMES] [SIZE] [THREADS]
set -eu
bench=${1:-build-render-rel/bench/render/render-bench}
rounds=${2:-3}
frames=${3:-8}
size=${4:-512}
threads=${5:-2}
viewer=$(command -v viewer || true)
[ -n "$viewer" ] || { echo "embree-tools' viewer not installed (apt-get install embree-tools)"; exit 77; }
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
view="0.6 0.4 3 0 0 0 40"

"$bench" --write-obj "$dir/bunny.obj" --section none >/dev/null
echo "mesh: bunny00.off (libcgal-demo), ${size}x${size}, $threads threads, view eye (0.6 0.4 3) -> (0 0 0), fov 40"
echo "cpu: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//'), load: $(cut -d' ' -f1-3 /proc/loadavg)"
i=1
sum_v=0
sum_o=0
while [ $i -le "$rounds" ]; do
        v=$("$viewer" -i "$dir/bunny.obj" --size "$size" "$size" --vp 0.6 0.4 3 --vi 0 0 0 --vu 0 1 0 --fov 40 \
                --threads "$threads" --benchmark 2 "$frames" 2>&1 | awk '/BENCHMARK_RENDER_MRAYPS_AVG /{print $2}')
        o=$("$bench" --section primary --frames "$frames" --size "$size" "$size" --threads "$threads" \
                --view $view | awk '/BENCH_RENDER_MRAYPS_CS16/{print $2}')
        echo "round $i: embree viewer ${v} Mrays/s, render-bench direct cs16 ${o} Mrays/s, ratio $(echo "$o $v" | awk '{printf "%.2f", $1/$2}')"
        echo "$o $v" | awk '{printf "%.4f\n", $1/$2}' >> "$dir/ratios"
        sum_v=$(echo "$sum_v $v" | awk '{print $1+$2}')
        sum_o=$(echo "$sum_o $o" | awk '{print $1+$2}')
        i=$((i + 1))
done
echo "median of the per-round ratios: $(sort -n "$dir/ratios" | awk '{a[NR]=$1} END{printf "%.2f", NR%2 ? a[(NR+1)/2] : (a[NR/2]+a[NR/2+1])/2}')"
echo "mean over $rounds rounds: viewer $(echo "$sum_v $rounds" | awk '{printf "%.3f", $1/$2}') Mrays/s," \
     "render-bench $(echo "$sum_o $rounds" | awk '{printf "%.3f", $1/$2}') Mrays/s," \
     "ratio $(echo "$sum_o $sum_v" | awk '{printf "%.2f", $1/$2}')"
# Wall-clock rays/s swing with the machine's load; CPU time per frame does
# not count time spent waiting for a CPU: rays per CPU-second of the two
# programs, from the difference of a 4- and a 24-frame run (set-up cancels).
cpf="$(dirname "$0")/cpu-per-frame.py"
if command -v python3 >/dev/null; then
        vc=$(python3 "$cpf" 4 24 2 -- "$viewer" -i "$dir/bunny.obj" --size "$size" "$size" --vp 0.6 0.4 3 --vi 0 0 0 \
                --vu 0 1 0 --fov 40 --threads "$threads" --benchmark 0 {frames})
        oc=$(python3 "$cpf" 4 24 2 -- "$bench" --section direct --frames {frames} --size "$size" "$size" \
                --threads "$threads" --view $view)
        echo "cpu time per frame: embree viewer ${vc} s, render-bench ${oc} s;" \
             "Mrays per cpu-second: viewer $(echo "$size $vc" | awk '{printf "%.2f", $1*$1/$2/1e6}')," \
             "render-bench $(echo "$size $oc" | awk '{printf "%.2f", $1*$1/$2/1e6}'), ratio $(echo "$vc $oc" | awk '{printf "%.2f", $1/$2}')"
fi
echo "full primary table (last round):"
"$bench" --section primary --frames "$frames" --size "$size" "$size" --threads "$threads" --view $view
