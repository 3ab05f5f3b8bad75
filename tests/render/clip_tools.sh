#!/bin/sh
# A mesh with a hole cut by a clip plane (issue 15): the path-traced EXR
# that test_render_clip writes, as OpenImageIO's iinfo --stats sees it:
# no NaN or Inf, values within [0, 4] (the test's own bound is 2.45).
# usage: clip_tools.sh TEST_RENDER_CLIP_BINARY
set -eu
bin=$1
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
command -v iinfo >/dev/null || { echo "SKIP: iinfo not installed"; exit 77; }
"$bin" "$dir" >/dev/null
test -s "$dir/clip_hole.exr" || { echo "FAIL: no clip_hole.exr"; exit 1; }
iinfo --stats "$dir/clip_hole.exr" > "$dir/stats.txt"
cat "$dir/stats.txt"
fail=0
if grep -Eq 'NanCount: *[1-9]|InfCount: *[1-9]' "$dir/stats.txt"; then
        echo "FAIL: iinfo --stats counts NaN/Inf"; fail=1
else
        echo "ok: no NaN/Inf"
fi
# Stats Min/Max lines: one value per channel (R G B A N.X N.Y N.Z Z first
# 4 are beauty). Beauty and normals within [-1, 4]; depth is positive.
min=$(grep -E '^ +Stats Min: ' "$dir/stats.txt" | head -1 | sed 's/.*Min: *//; s/([^)]*)//g')
max=$(grep -E '^ +Stats Max: ' "$dir/stats.txt" | head -1 | sed 's/.*Max: *//; s/([^)]*)//g')
echo "min: $min"
echo "max: $max"
if echo "$min" | awk '{ for (i = 1; i <= 4; i++) if ($i < 0) exit 1 }' &&
   echo "$max" | awk '{ for (i = 1; i <= 4; i++) if ($i > 4) exit 1 }'; then
        echo "ok: beauty within [0, 4]"
else
        echo "FAIL: beauty out of [0, 4]"; fail=1
fi
exit $fail
