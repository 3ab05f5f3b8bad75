#!/bin/sh
# The written EXR files as the reference tools see them: OpenEXR's
# exrheader (channels, compression, attributes), OpenImageIO's iinfo
# (resolution, channel list, --stats) and idiff (half vs float within
# half precision; another seed must differ).
# usage: exr_tools.sh EXR_SAMPLE_BINARY
set -eu
bin=$1
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
fail=0
check() { # description, then a command that must succeed
        d=$1; shift
        if "$@" >/dev/null 2>&1; then echo "ok: $d"; else echo "FAIL: $d"; fail=1; fi
}
"$bin" "$dir"

for t in exrheader iinfo idiff; do
        command -v $t >/dev/null || { echo "SKIP: $t not installed"; exit 77; }
done

exrheader "$dir/float.exr" > "$dir/float.hdr"
exrheader "$dir/half.exr" > "$dir/half.hdr"
for ch in R G B A diffuse.R diffuse.G diffuse.B specular.R specular.G specular.B albedo.R albedo.G albedo.B N.X N.Y N.Z Z; do
        check "exrheader lists channel $ch, 32-bit float" grep -Eq "^ +$ch, +32-bit floating-point" "$dir/float.hdr"
done
check "exrheader: half file channels are 16-bit" grep -Eq "^ +R, +16-bit floating-point" "$dir/half.hdr"
check "exrheader: zip compression" grep -Eq "^compression .*zip" "$dir/float.hdr"
check "exrheader: piz compression" grep -Eq "^compression .*piz" "$dir/half.hdr"
check "exrheader: data window 64x48" grep -Eq "^dataWindow .*\(0 0\) - \(63 47\)" "$dir/float.hdr"
check "exrheader: brdfd.integrator = path" grep -Eq '^brdfd.integrator \(type string\): "path"' "$dir/float.hdr"
check "exrheader: brdfd.model lists both slots" grep -Eq '^brdfd.model \(type string\): "blinn-heightfield,phong"' "$dir/float.hdr"
check "exrheader: brdfd.evaluator" grep -Eq '^brdfd.evaluator \(type string\): "cs16,exact"' "$dir/float.hdr"
check "exrheader: brdfd.spp = 16" grep -Eq '^brdfd.spp \(type int\): 16' "$dir/float.hdr"
check "exrheader: brdfd.render_seconds is a double" grep -Eq '^brdfd.render_seconds \(type double\)' "$dir/float.hdr"

iinfo -v "$dir/float.exr" > "$dir/iinfo.txt"
check "iinfo: 64 x 48, 17 channels, float" grep -Eq "64 x +48, 17 channel, float" "$dir/iinfo.txt"
check "iinfo: channel list" grep -Eq "channel list: R, G, B, A, " "$dir/iinfo.txt"
iinfo --stats "$dir/float.exr" > "$dir/stats.txt"
# Alpha is 1 on the geometry and 0 on the background, both present.
check "iinfo --stats: alpha min 0 max 1" sh -c "grep -E '^ +Stats Min: ' '$dir/stats.txt' | grep -q ' 0.000000' && grep -E '^ +Stats Max: ' '$dir/stats.txt' | grep -q ' 1.000000'"
check "iinfo --stats: no NaN/Inf" sh -c "grep -E 'NanCount: *[1-9]|InfCount: *[1-9]' '$dir/stats.txt'; test \$? -eq 1"

check "idiff: half within 4e-3 of float" idiff -fail 0.004 -failpercent 0 "$dir/float.exr" "$dir/half.exr"
if idiff -fail 0.004 "$dir/float.exr" "$dir/seed2.exr" >/dev/null 2>&1; then
        echo "FAIL: idiff: another seed should differ"; fail=1
else
        echo "ok: idiff: another seed differs"
fi
# ZIP/ZIPS deflated by our compress_fn (ISA-L, the default for float;
# libdeflate; our own deflate, exr_deflate.c, the default for half)
# against OpenEXRCore's own (zlib): other bytes, the same pixels, read by
# OpenEXR's C++ library (idiff through OpenImageIO; exrmaketiled decodes
# every pixel) and exrheader.
for f in zip-zlib half-zip half-zip-zlib half-zips half-zips-zlib zip-libdeflate half-zip-libdeflate half-zips-libdeflate \
         zip-runs half-zip-runs half-zips-runs; do
        check "exrheader reads $f.exr" sh -c "exrheader '$dir/$f.exr' | grep -Eq '^compression .*zip'"
done
check "exrheader: half-zips.exr is zips (one scanline)" sh -c "exrheader '$dir/half-zips.exr' | grep -Eq '^compression .*zip, individual scanlines'"
for pair in "float zip-zlib" "half-zip half-zip-zlib" "half-zips half-zips-zlib" "half-zip half-zips" \
            "zip-libdeflate zip-zlib" "half-zip-libdeflate half-zip-zlib" "half-zips-libdeflate half-zips-zlib" \
            "zip-runs zip-zlib" "half-zip-runs half-zip-zlib" "half-zips-runs half-zips-zlib"; do
        set -- $pair
        check "idiff: $1.exr and $2.exr have identical pixels" idiff -fail 0 -failpercent 0 -warn 0 "$dir/$1.exr" "$dir/$2.exr"
done
for pair in "half-zip half-zip-zlib" "half-zip half-zip-libdeflate" "half-zip-libdeflate half-zip-zlib" \
            "half-zips half-zips-libdeflate" "float zip-libdeflate" "half-zip half-zip-runs" "half-zips half-zips-runs" \
            "float zip-runs"; do
        set -- $pair
        if cmp -s "$dir/$1.exr" "$dir/$2.exr"; then
                echo "FAIL: $1.exr and $2.exr should differ in bytes (is the chosen compressor used?)"; fail=1
        else
                echo "ok: $1.exr and $2.exr differ in bytes"
        fi
done
check "exrmaketiled decodes half-zip.exr (OpenEXR's C++ reader)" exrmaketiled "$dir/half-zip.exr" "$dir/tiled.exr"
check "idiff: the re-tiled file has the zlib file's pixels" idiff -fail 0 -failpercent 0 -warn 0 "$dir/tiled.exr" "$dir/half-zip-zlib.exr"
check "exrmaketiled decodes float.exr" exrmaketiled "$dir/float.exr" "$dir/tiled-float.exr"
check "idiff: re-tiled float.exr = zip-zlib.exr" idiff -fail 0 -failpercent 0 -warn 0 "$dir/tiled-float.exr" "$dir/zip-zlib.exr"
for f in half-zips half-zip-libdeflate half-zip-runs half-zips-runs; do
        check "exrmaketiled decodes $f.exr" exrmaketiled "$dir/$f.exr" "$dir/tiled-$f.exr"
        check "idiff: re-tiled $f.exr = half-zip-zlib.exr" idiff -fail 0 -failpercent 0 -warn 0 "$dir/tiled-$f.exr" "$dir/half-zip-zlib.exr"
done

check "exrmaketiled decodes zip-runs.exr" exrmaketiled "$dir/zip-runs.exr" "$dir/tiled-zip-runs.exr"
# a smooth sphere: our deflate's short matches (distances 2-4, 4 bytes and
# more: its second pass) and channel-line repeats, read by OpenEXR's C++ reader
check "exrmaketiled decodes smooth-runs.exr" exrmaketiled "$dir/smooth-runs.exr" "$dir/tiled-smooth-runs.exr"
check "idiff: re-tiled smooth-runs.exr = smooth-zlib.exr" idiff -fail 0 -failpercent 0 -warn 0 "$dir/tiled-smooth-runs.exr" "$dir/smooth-zlib.exr"
check "idiff: smooth-runs.exr = smooth-zlib.exr" idiff -fail 0 -failpercent 0 -warn 0 "$dir/smooth-runs.exr" "$dir/smooth-zlib.exr"
check "idiff: re-tiled zip-runs.exr = zip-zlib.exr" idiff -fail 0 -failpercent 0 -warn 0 "$dir/tiled-zip-runs.exr" "$dir/zip-zlib.exr"

check "png preview is a PNG" sh -c "head -c 8 '$dir/preview.png' | od -An -c | grep -q 'P   N   G'"
exit $fail
