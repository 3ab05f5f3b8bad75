#!/usr/bin/env bash
# meson install --destdir into a temporary tree, then check, as an operator
# would find it:
#  - the installed files equal tests/install/expected.txt (nothing missing,
#    nothing unlisted);
#  - the man pages pass `mandoc -T lint` (warnings count);
#  - every configuration key `brdfd --print-config` prints is described in
#    brdfd.conf(5), every brdfd option of `brdfd --help` in brdfd(8), every
#    brdfctl command of `brdfctl --help` and every option of each command's
#    --help in brdfctl(1);
#  - every Documentation= of the installed units points at an installed file
#    or man page.
# usage: test_install.sh BUILD_DIR SOURCE_DIR
set -euo pipefail
build=$1 src=$2
command -v mandoc >/dev/null || { echo "mandoc missing (scripts/install-deps.sh --test)"; exit 77; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
fail=0
bad() { echo "FAIL: $*"; fail=1; }

meson install -C "$build" --destdir "$tmp/root" --no-rebuild --quiet >"$tmp/install.log" 2>&1 ||
        { cat "$tmp/install.log"; echo "FAIL: meson install"; exit 1; }

opt() { meson introspect "$build" --buildoptions |
        python3 -c "import json,sys; print([o['value'] for o in json.load(sys.stdin) if o['name']=='$1'][0])"; }
prefix=$(opt prefix) libdir=$(opt libdir)
case $libdir in /*) ;; *) libdir=$prefix/$libdir ;; esac
unitdir=$(find "$tmp/root" -name brdfd.socket -printf '%h\n' | sed "s|^$tmp/root||")
userunitdir=$(find "$tmp/root" -name 'brdfd-tunnel@.service' -printf '%h\n' | sed "s|^$tmp/root||")
sysusersdir=$(find "$tmp/root" -path '*sysusers.d/brdfd.conf' -printf '%h\n' | sed "s|^$tmp/root||")
[ -n "$unitdir" ] || bad "no brdfd.socket installed"
[ -n "$sysusersdir" ] || bad "no sysusers.d/brdfd.conf installed"

(cd "$tmp/root" && find . \( -type f -o -type l \) | sed 's|^\.||') |
        sed -e "s|^$libdir/|LIBDIR/|" -e "s|^$unitdir/|UNITDIR/|" \
            -e "s|^$userunitdir/|USERUNITDIR/|" -e "s|^$sysusersdir/|SYSUSERSDIR/|" -e "s|^$prefix/|PREFIX/|" | sort >"$tmp/got"
grep -v '^#' "$src/tests/install/expected.txt" | sort >"$tmp/want"
if ! diff -u "$tmp/want" "$tmp/got" >"$tmp/diff"; then
        cat "$tmp/diff"; bad "installed tree differs from tests/install/expected.txt (- missing, + unlisted)"
fi

# The installed Python package names the installed libbrdfclient (by its
# soname) for its EXR decode (client/python/brdfd/_exrlib.py).
cfg=$(find "$tmp/root" -path '*/brdfd/_config.py' | head -1)
if [ -n "$cfg" ]; then
        lib=$(sed -n 's/^BRDFCLIENT_INSTALLED = "\(.*\)"$/\1/p' "$cfg")
        [ "$lib" = "$libdir/libbrdfclient.so.0" ] || bad "_config.py: BRDFCLIENT_INSTALLED = '$lib', not $libdir/libbrdfclient.so.0"
        [ -e "$tmp/root$lib" ] || bad "_config.py names $lib, which is not installed"
fi

man=$tmp/root$prefix/share/man
for page in man1/brdfctl.1 man5/brdfd.conf.5 man8/brdfd.8; do
        [ -f "$man/$page" ] || { bad "$page not installed"; continue; }
        mandoc -T lint -W warning "$man/$page" || bad "mandoc -T lint $page"
done

# Words a man page defines: the arguments of .It lines (Cm keys, Ic commands,
# Fl options), split at commas and spaces.
defined() { sed -n 's/^\.It //p' "$1" | tr ', ' '\n\n' | sed 's/^\\-/-/' | grep -v '^$' | sort -u; }
defined "$man/man5/brdfd.conf.5" >"$tmp/conf-words"
"$tmp/root$prefix/sbin/brdfd" --print-config -c /dev/null | sed -n 's/^\([a-z_0-9]*\) =.*/\1/p' >"$tmp/keys"
[ -s "$tmp/keys" ] || bad "brdfd --print-config printed no keys"
while read -r k; do grep -qx "$k" "$tmp/conf-words" || bad "brdfd.conf(5) does not describe key $k"; done <"$tmp/keys"
while read -r w; do
        case $w in [a-z]*_*) grep -qx "$w" "$tmp/keys" || bad "brdfd.conf(5) describes $w, which brdfd does not know";; esac
done < <(sed -n 's/^\.It Cm //p' "$man/man5/brdfd.conf.5" | tr ', ' '\n\n' | grep -v '^$')

sed -n 's/^\.It Fl .*Fl \\-\([a-z-]*\).*/--\1/p;s/^\.It Fl \\-\([a-z-]*\).*/--\1/p' "$man/man8/brdfd.8" | sort -u >"$tmp/brdfd-opts"
"$tmp/root$prefix/sbin/brdfd" --help | grep -o -- '--[a-z][a-z-]*' | sort -u | while read -r o; do
        grep -qx -- "$o" "$tmp/brdfd-opts" || bad "brdfd(8) does not describe option $o"
done

"$tmp/root$prefix/bin/brdfctl" --help | sed -n '/^commands:/,/^$/p' | awk 'NR>1 && NF {print $1}' >"$tmp/cmds"
[ -s "$tmp/cmds" ] || bad "brdfctl --help lists no commands"
while read -r c; do grep -q "^\.It Ic $c\b" "$man/man1/brdfctl.1" || bad "brdfctl(1) does not describe command $c"; done <"$tmp/cmds"
# ... and every option of each command's --help (mdoc writes --x as \-x).
while read -r c; do
        while read -r o; do
                grep -q -- "Fl \\\\-${o#--}\b" "$man/man1/brdfctl.1" || bad "brdfctl(1) does not describe option $o of $c"
        done < <("$tmp/root$prefix/bin/brdfctl" "$c" --help | grep -o -- '--[a-z][a-z-]*' | sort -u)
done <"$tmp/cmds"

for unit in $unitdir/brdfd.service $unitdir/brdfd.socket "$userunitdir/brdfd-tunnel@.service"; do
        for d in $(sed -n 's/^Documentation=//p' "$tmp/root$unit"); do
                case $d in
                file:*) [ -f "$tmp/root${d#file:}" ] || bad "$unit: Documentation=$d is not installed" ;;
                man:*) p=${d#man:}; name=${p%(*}; sec=${p#*(}; sec=${sec%)}
                       [ -f "$man/man$sec/$name.$sec" ] || bad "$unit: Documentation=$d is not installed" ;;
                *) bad "$unit: Documentation=$d: unknown scheme" ;;
                esac
        done
done

[ $fail = 0 ] && echo "installed tree, man pages and Documentation= links OK ($(wc -l <"$tmp/got") files)"
exit $fail
