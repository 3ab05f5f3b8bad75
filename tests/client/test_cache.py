"""brdfctl's persistent mesh cache through a real brdfd (docs/brdfctl.md,
"Mesh cache"; issue #14 goal 4).

A warm render gives the cold render's scene id (the SHA-256 of the arrays
sent) and pixels, and starts no importer process (strace -f: no
`__import-mesh` exec, where the cold render has exactly one); a mesh file
changed with its size and mtime restored is imported again; truncated and
byte-flipped entries are recovered; --cache-max bounds the directory; two
brdfctl processes filling one small cache at once leave only valid entries
(checked by a reader of the entry format written here, against its
documented layout); an XDG_CACHE_HOME that cannot be used is a warning,
not an error; --no-cache and BRDFCTL_CACHE_MAX=0 write nothing. brdfctl's
own process loads none of VTK, DCMTK, assimp and cairo for a render
(the importer child loads brdfctl-assimp.so), cairo only for --sheet, and
names a module it cannot find.
argv: brdfctl brdfd source-root."""

import hashlib
import json
import os
import shutil
import stat
import struct
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from brdftest import Ctl, Daemon, check, finish, png_size, temp_dir  # noqa: E402

BRDFCTL, BRDFD, SRC = sys.argv[1], sys.argv[2], sys.argv[3]
tmp = temp_dir()
XDG = os.path.join(tmp, "xdg")
CACHE = os.path.join(XDG, "brdfd")
HAVE_STRACE = shutil.which("strace") is not None


def cache_env(**extra):
    env = {"XDG_CACHE_HOME": XDG, "BRDFCTL_CACHE_MAX": ""}
    env.update(extra)
    return env


def entries():
    if not os.path.isdir(CACHE):
        return []
    return sorted(os.path.join(CACHE, n) for n in os.listdir(CACHE) if n.endswith(".mesh"))


def entry_valid(path):
    """The documented layout (client/meshcache.c): header, arrays, SHA-256
    trailer over everything before it; the file named after the key."""
    with open(path, "rb") as f:
        data = f.read()
    if len(data) < 192 + 32 or data[:8] != b"BRDFMSH\n":
        return False
    version, hdr, total = struct.unpack_from("<IIQ", data, 8)
    if version != 2 or hdr != 192 or total != len(data):
        return False
    if hashlib.sha256(data[:-32]).digest() != data[-32:]:
        return False
    key = data[24:56]
    if os.path.basename(path) != key.hex() + ".mesh":
        return False
    nv, nt, na = struct.unpack_from("<III", data, 112)
    size = 192 + 32
    for i in range(na):
        kind, _, n = struct.unpack_from("<IIQ", data, 128 + 16 * i)
        if n != 12 * (nt if kind == 3 else nv):
            return False
        size += n
    return size == len(data)


HEAVY = []  # libraries of VTK, DCMTK, assimp or cairo brdfctl itself opened in the last importer_execs run
CHILD = []  # libraries the importer children of that run opened


def importer_execs(ctl, args, env):
    """Runs brdfctl under strace -f; returns (rc, stdout, importer execs).
    HEAVY gets the VTK, DCMTK, assimp and cairo libraries (and brdfctl's
    modules of them) that brdfctl's own process opened: it loads them only
    for volumes, DICOM, imports (in the importer child) and contact sheets
    (client/modules.c). CHILD gets those the importer children opened."""
    log = os.path.join(tmp, "strace.log")
    e = ctl.env(env)
    # LeakSanitizer cannot run under ptrace (it aborts); every command
    # run here also runs without strace, with leak checks, in this test.
    e["ASAN_OPTIONS"] = (e.get("ASAN_OPTIONS", "") + ":detect_leaks=0").lstrip(":")
    p = subprocess.run(["strace", "-f", "-qq", "-e", "trace=execve,open,openat", "-o", log, ctl.exe] + list(args),
                       capture_output=True, text=True, env=e, timeout=600)
    with open(log) as f:
        lines = f.readlines()
    children = {line.split()[0] for line in lines if "execve(" in line and "__import-mesh" in line and "= 0" in line}
    heavy = ("libvtk", "libdcm", "libassimp", "libcairo", "brdfctl-assimp.so", "brdfctl-sheet.so",
             "brdfctl-volume.so", "brdfctl-dicom.so")
    opened = [(line.split()[0], line.split('"')[1]) for line in lines
              if "open" in line and '"' in line and " = -1 " not in line and any(h in line for h in heavy)]
    HEAVY[:] = [f for pid, f in opened if pid not in children]
    CHILD[:] = [f for pid, f in opened if pid in children]
    return p.returncode, p.stdout, len(children)


def same_pixels(a, b):
    """idiff (OpenImageIO, not brdfd's reader) finds no pixel that differs
    at all (-fail 0: any difference fails)."""
    p = subprocess.run(["idiff", "-fail", "0", "-warn", "0", a, b], capture_output=True, text=True)
    return p.returncode == 0


def scene(dirname, mesh="femur.off", width=48, height=32, copies=2):
    """The demo's femur scene, small: copies placements of one file."""
    os.makedirs(dirname, exist_ok=True)
    shutil.copy(os.path.join(SRC, "client", "demo", "femur.off"), os.path.join(dirname, mesh))
    with open(os.path.join(SRC, "client", "demo", "femur-six-models.json")) as f:
        doc = json.load(f)
    doc.pop("$schema", None)
    doc["meshes"] = doc["meshes"][:copies]
    for m in doc["meshes"]:
        m["path"] = mesh
    doc["materials"] = doc["materials"][:max(1, copies)]
    doc["camera"]["width"], doc["camera"]["height"] = width, height
    path = os.path.join(dirname, "scene.json")
    with open(path, "w") as f:
        json.dump(doc, f)
    return path


def render(ctl, scene_path, out, *extra, env=None):
    rc, doc, err = ctl.json(*extra, "render", scene_path, "--out", out, env=env or cache_env())
    check(rc == 0, "render %s %s: exit %d: %s" % (scene_path, extra, rc, err))
    return doc, err


def test_warm_skips_import(ctl):
    sp = scene(os.path.join(tmp, "warm"))
    cold_out, warm_out = os.path.join(tmp, "cold.exr"), os.path.join(tmp, "warm.exr")
    if HAVE_STRACE:
        rc, out, n = importer_execs(ctl, ["--json", "render", sp, "--out", cold_out], cache_env())
        check(rc == 0 and n == 1, "cold render: exit %d, %d importer processes (expected 1)" % (rc, n))
        check(not HEAVY, "cold render: brdfctl itself loaded none of VTK, DCMTK, assimp, cairo: %s" % HEAVY[:3])
        check(any(f.endswith("/brdfctl-assimp.so") for f in CHILD) and any("libassimp" in f for f in CHILD),
              "cold render: the importer child loaded brdfctl-assimp.so and libassimp: %s" % CHILD[:4])
        cold = json.loads(out)
        rc, out, n = importer_execs(ctl, ["--json", "render", sp, "--out", warm_out], cache_env())
        check(rc == 0 and n == 0, "warm render: exit %d, %d importer processes (expected 0)" % (rc, n))
        check(not HEAVY, "warm render: no VTK, DCMTK, assimp or cairo library loaded: %s" % HEAVY[:3])
        warm = json.loads(out)
    else:
        check(False, "strace is missing (scripts/install-deps.sh --test): the importer cannot be watched")
        cold, _ = render(ctl, sp, cold_out)
        warm, _ = render(ctl, sp, warm_out)
    check(cold.get("mesh_cache", {}).get("miss") == 1 and cold["mesh_cache"].get("hit") == 0,
          "cold: one miss (one file for two meshes): %s" % cold.get("mesh_cache"))
    check(warm.get("mesh_cache", {}).get("hit") == 1 and warm["mesh_cache"].get("miss") == 0,
          "warm: one hit: %s" % warm.get("mesh_cache"))
    check(cold.get("scene_id") and cold.get("scene_id") == warm.get("scene_id"),
          "warm scene id (the arrays' SHA-256) equals cold: %s %s" % (cold.get("scene_id"), warm.get("scene_id")))
    check(warm.get("upload", {}).get("skipped_transfer") is True, "warm: the daemon had the scene, nothing sent")
    check(same_pixels(cold_out, warm_out), "warm render's pixels equal the cold render's")
    nocache, _ = render(ctl, sp, os.path.join(tmp, "nocache.exr"), "--no-cache")
    check(nocache.get("scene_id") == cold.get("scene_id") and nocache.get("mesh_cache", {}).get("off") == 1,
          "--no-cache: the same arrays, no cache: %s" % nocache.get("mesh_cache"))
    st = os.stat(CACHE)
    check(stat.S_IMODE(st.st_mode) == 0o700, "cache directory mode %o" % stat.S_IMODE(st.st_mode))
    ents = entries()
    check(len(ents) == 1 and all(entry_valid(e) for e in ents), "one valid entry: %s" % ents)
    for e in ents:
        check(stat.S_IMODE(os.stat(e).st_mode) == 0o600, "entry mode %o" % stat.S_IMODE(os.stat(e).st_mode))
    return sp, cold


def test_changed_file(ctl, sp, cold):
    """Same size, mtime restored: only the content hash can tell."""
    mesh = os.path.join(os.path.dirname(sp), "femur.off")
    st = os.stat(mesh)
    with open(mesh, "rb") as f:
        data = bytearray(f.read())
    lines = data.split(b"\n")
    # The first vertex line (after "OFF" and the counts): change one digit.
    v = lines[3]
    i = max(k for k in range(len(v)) if chr(v[k]).isdigit())
    v[i] = ord("1") if v[i] != ord("1") else ord("2")
    lines[3] = v
    new = b"\n".join(lines)
    check(len(new) == len(data), "same size")
    with open(mesh, "wb") as f:
        f.write(new)
    os.utime(mesh, ns=(st.st_atime_ns, st.st_mtime_ns))
    st2 = os.stat(mesh)
    check(st2.st_size == st.st_size and st2.st_mtime_ns == st.st_mtime_ns, "size and mtime restored")
    out = os.path.join(tmp, "changed.exr")
    if HAVE_STRACE:
        rc, o, n = importer_execs(ctl, ["--json", "render", sp, "--out", out], cache_env())
        check(rc == 0 and n == 1, "changed file: imported again (%d importer processes)" % n)
        doc = json.loads(o)
    else:
        doc, _ = render(ctl, sp, out)
    check(doc.get("mesh_cache", {}).get("stale") == 1, "changed file: stale entry: %s" % doc.get("mesh_cache"))
    ref, _ = render(ctl, sp, os.path.join(tmp, "changed-ref.exr"), "--no-cache")
    check(doc.get("scene_id") != cold.get("scene_id") and doc.get("scene_id") == ref.get("scene_id"),
          "changed file: the new content's arrays (scene id of an uncached import)")
    again, _ = render(ctl, sp, out)
    check(again.get("mesh_cache", {}).get("hit") == 1 and again.get("scene_id") == ref.get("scene_id"),
          "the replaced entry hits")


def export(ctl, f, *args, env=None):
    """brdfctl [args] export --mesh f: (exit code, stdout bytes, stderr)."""
    p = subprocess.run([ctl.exe] + list(args) + ["export", "--mesh", f], capture_output=True,
                       env=ctl.env(env or cache_env()), timeout=600)
    return p.returncode, p.stdout, p.stderr.decode(errors="replace")


def test_corrupt(ctl):
    sp = scene(os.path.join(tmp, "corrupt"))
    before = set(entries())
    ref, _ = render(ctl, sp, os.path.join(tmp, "c0.exr"))
    new = sorted(set(entries()) - before)
    check(len(new) == 1, "one new entry for the scene's file: %s" % new)
    if len(new) != 1:
        return
    target = new[0]
    with open(target, "rb") as f:
        good = f.read()
    cases = [("truncated to 0", b""), ("truncated to the header", good[:192]),
             ("truncated by one byte", good[:-1]), ("one byte more", good + b"\0"),
             ("a flipped bit in the header", good[:100] + bytes([good[100] ^ 4]) + good[101:]),
             ("a flipped bit in the arrays", good[:5000] + bytes([good[5000] ^ 1]) + good[5001:]),
             ("a flipped bit in the checksum", good[:-3] + bytes([good[-3] ^ 128]) + good[-2:]),
             ("garbage", os.urandom(len(good)))]
    for what, data in cases:
        with open(target, "wb") as f:
            f.write(data)
        doc, err = render(ctl, sp, os.path.join(tmp, "c2.exr"))
        check(doc.get("mesh_cache", {}).get("corrupt") == 1, "%s: corrupt: %s" % (what, doc.get("mesh_cache")))
        check(doc.get("scene_id") == ref.get("scene_id"), "%s: imported again, same arrays" % what)
        check(os.path.exists(target) and entry_valid(target), "%s: a good entry in its place" % what)
        with open(target, "rb") as f:
            check(f.read() == good, "%s: the entry rewritten as before" % what)


def test_bound(ctl):
    d = os.path.join(tmp, "bound")
    os.makedirs(d, exist_ok=True)
    files = []
    for name in ("liver-lesion.off", "liver-below.off", "femur.off"):
        shutil.copy(os.path.join(SRC, "client", "demo", name), d)
        files.append(os.path.join(d, name))
    shutil.rmtree(CACHE, ignore_errors=True)
    sizes = []
    for f in files:
        rc, _, err = export(ctl, f)
        check(rc == 0, "export --mesh %s: %s" % (f, err))
        sizes.append(sum(os.path.getsize(e) for e in entries()) - sum(sizes))
    bound = sizes[1] + sizes[2] + 100  # the two newest
    total = lambda: sum(os.path.getsize(e) for e in entries())  # noqa: E731
    check(total() == sum(sizes) and len(entries()) == 3, "three entries before the bound")
    # A hit writes nothing; the next store evicts down to the bound.
    shutil.copy(files[0], os.path.join(d, "again.off"))
    rc, _, err = export(ctl, os.path.join(d, "again.off"), "--cache-max", str(bound))
    check(rc == 0 and total() <= bound, "--cache-max %d holds: %d bytes" % (bound, total()))
    shutil.copy(files[1], os.path.join(d, "again2.off"))
    rc, _, err = export(ctl, os.path.join(d, "again2.off"), env=cache_env(BRDFCTL_CACHE_MAX=str(bound)))
    check(rc == 0 and total() <= bound, "BRDFCTL_CACHE_MAX=%d holds: %d bytes" % (bound, total()))
    for bad in ("abc", "-1", "1T"):
        rc, _, err = ctl.run("--cache-max", bad, "health", env=cache_env())
        check(rc == 2 and "--cache-max" in err, "--cache-max %s: exit 2 naming it (%d, %r)" % (bad, rc, err))
    rc, _, err = export(ctl, files[0], env=cache_env(BRDFCTL_CACHE_MAX="lots"))
    check(rc == 0 and "BRDFCTL_CACHE_MAX" in err, "a bad BRDFCTL_CACHE_MAX: a warning naming it (%r)" % err)
    shutil.rmtree(CACHE, ignore_errors=True)
    for args, env in ((["--no-cache"], cache_env()), (["--cache-max", "0"], cache_env()),
                      ([], cache_env(BRDFCTL_CACHE_MAX="0"))):
        rc, _, err = export(ctl, files[2], *args, env=env)
        check(rc == 0 and not entries(), "%s %s: nothing written" % (args, env.get("BRDFCTL_CACHE_MAX")))


def test_concurrent(ctl):
    """Two brdfctl processes import four files into a cache that holds
    about two: entries are written, hit and evicted under each other."""
    d = os.path.join(tmp, "conc")
    os.makedirs(d, exist_ok=True)
    files = []
    for i, name in enumerate(("liver-lesion.off", "liver-below.off", "femur.off", "liver-lesion.off")):
        dst = os.path.join(d, "%d-%s" % (i, name))
        shutil.copy(os.path.join(SRC, "client", "demo", name), dst)
        files.append(dst)
    ref = {}
    for f in files:
        p = subprocess.run([ctl.exe, "--no-cache", "export", "--mesh", f], capture_output=True,
                           env=ctl.env(cache_env()))
        ref[f] = p.stdout
    shutil.rmtree(CACHE, ignore_errors=True)
    bound = 2 * max(len(v) for v in ref.values())
    script = ("for r in 1 2 3; do for f in \"$@\"; do \"$BRDFCTL\" --cache-max %d export --mesh \"$f\""
              " > \"$f.$$.$r.out\" || echo FAIL $f; done; done" % bound)
    env = ctl.env(cache_env(BRDFCTL=ctl.exe))
    procs = [subprocess.Popen(["bash", "-c", script, "sh"] + order, env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
             for order in (files, files[::-1])]
    results = [p.communicate(timeout=800) for p in procs]
    for out, err in results:
        check("FAIL" not in out, "concurrent exports all succeeded: %s %s" % (out, err[-500:]))
    bad = 0
    for name in os.listdir(d):
        if name.endswith(".out"):
            f = os.path.join(d, name.split(".off.")[0] + ".off")
            with open(os.path.join(d, name), "rb") as fh:
                bad += fh.read() != ref[f]
    check(bad == 0, "every concurrent export equals the uncached one (%d differ)" % bad)
    check(all(entry_valid(e) for e in entries()), "every entry left is valid")
    left = [n for n in os.listdir(CACHE) if not n.endswith(".mesh")]
    check(not left, "no temporary files left: %s" % left)


def test_unusable(ctl):
    sp = scene(os.path.join(tmp, "unusable"))
    blocker = os.path.join(tmp, "a-file")
    with open(blocker, "w") as f:
        f.write("not a directory\n")
    for what, env in (("XDG_CACHE_HOME a regular file", cache_env(XDG_CACHE_HOME=blocker)),
                      ("XDG_CACHE_HOME/brdfd a regular file", cache_env(XDG_CACHE_HOME=tmp + "/fake")),):
        if "fake" in env["XDG_CACHE_HOME"]:
            os.makedirs(env["XDG_CACHE_HOME"], exist_ok=True)
            with open(os.path.join(env["XDG_CACHE_HOME"], "brdfd"), "w") as f:
                f.write("x")
        doc, err = render(ctl, sp, os.path.join(tmp, "u.exr"), env=env)
        check(doc.get("ok") is True and doc.get("mesh_cache", {}).get("off") == 1, "%s: rendered without a cache" % what)
        check("warning: mesh cache off" in err and err.count("warning: mesh cache off") == 1,
              "%s: one warning: %r" % (what, err))
    if os.geteuid() != 0:
        ro = os.path.join(tmp, "ro")
        os.makedirs(ro)
        os.chmod(ro, 0o500)
        doc, err = render(ctl, sp, os.path.join(tmp, "u.exr"), env=cache_env(XDG_CACHE_HOME=ro))
        check(doc.get("ok") is True and "warning: mesh cache off" in err, "unwritable XDG_CACHE_HOME: a warning (%r)" % err)
        os.chmod(ro, 0o700)


def test_modules(ctl, sp):
    """brdfctl loads cairo (brdfctl-sheet.so) only for a contact sheet,
    and names a module it cannot find (client/modules.c)."""
    out, sheet = os.path.join(tmp, "m.exr"), os.path.join(tmp, "m-sheet.png")
    if HAVE_STRACE:
        rc, _, n = importer_execs(ctl, ["render", sp, "--out", out, "--sheet", sheet], cache_env())
        check(rc == 0, "render --sheet: exit %d" % rc)
        check(any(f.endswith("/brdfctl-sheet.so") for f in HEAVY) and any("libcairo" in f for f in HEAVY)
              and not any("assimp" in f for f in HEAVY),
              "--sheet: brdfctl-sheet.so and libcairo loaded, not assimp (%d importers): %s" % (n, HEAVY[:4]))
    else:
        rc, _, err = ctl.run("render", sp, "--out", out, "--sheet", sheet, env=cache_env())
        check(rc == 0, "render --sheet: exit %d: %s" % (rc, err))
    # One 48x32 tile: SHEET_GAP 8 around it, a text band of ceil(3 * 11 px)
    # (the font is 11 px, the least, for a tile this narrow).
    check(png_size(sheet) == (48 + 16, 32 + 33 + 16), "the sheet's size: %s" % (png_size(sheet),))
    # brdfctl alone in a directory: no module beside it or at ../LIBDIR/brdfd.
    lonely = os.path.join(tmp, "lonely", "bin")
    os.makedirs(lonely)
    exe = os.path.join(lonely, "brdfctl")
    shutil.copy(BRDFCTL, exe)
    env = dict(cache_env(), LD_LIBRARY_PATH=os.path.dirname(os.path.abspath(BRDFCTL)))
    alone = Ctl(exe, ctl.sock)
    rc, _, err = alone.run("render", sp, "--out", out, "--no-cache", env=env)
    if rc == 0:
        print("note: brdfctl found its modules in the configured installation directory; "
              "the missing-module messages are not checked")
        return
    check(rc == 4 and "femur.off: cannot load brdfctl's mesh import module brdfctl-assimp.so (assimp): "
          "not beside the executable" in err, "no assimp module: exit %d, %r" % (rc, err))
    rc, _, err = alone.run("render", sp, "--out", out, "--sheet", sheet, env=env)
    check(rc == 1 and "contact sheet: cannot load brdfctl's sheet module brdfctl-sheet.so (cairo): "
          "not beside the executable" in err, "no sheet module: exit %d, %r" % (rc, err))


def test_image_chunks(ctl, sp):
    """The image arrives whole in one chunk (libbrdfclient keeps the frame
    reader's buffer as the image, client/client.c chunk_decode) or in many
    (a daemon with 1 KiB chunks): the same EXR either way."""
    one = os.path.join(tmp, "one-chunk.exr")
    doc, _ = render(ctl, sp, one)
    sub = os.path.join(tmp, "chunks")
    os.makedirs(sub)
    d = Daemon(BRDFD, sub, extra=["image_chunk_bytes=1024"])
    try:
        many = os.path.join(tmp, "many-chunks.exr")
        doc2, _ = render(Ctl(BRDFCTL, d.sock), sp, many)
    finally:
        d.stop()
    check(doc.get("exr_bytes", 0) > 2 * 1024 and doc2.get("exr_bytes") == doc.get("exr_bytes")
          and os.path.getsize(many) == os.path.getsize(one) == doc["exr_bytes"],
          "EXR of %s bytes in one chunk and in 1 KiB chunks: %s, %s" % (
              doc.get("exr_bytes"), os.path.getsize(one), os.path.getsize(many)))
    check(same_pixels(one, many), "the same pixels from one chunk and from 1 KiB chunks")


def main():
    d = Daemon(BRDFD, tmp)
    try:
        ctl = Ctl(BRDFCTL, d.sock)
        sp, cold = test_warm_skips_import(ctl)
        test_changed_file(ctl, sp, cold)
        test_corrupt(ctl)
        test_bound(ctl)
        test_concurrent(ctl)
        test_unusable(ctl)
        test_modules(ctl, sp)
        test_image_chunks(ctl, sp)
    finally:
        d.stop()
    shutil.rmtree(tmp, ignore_errors=True)
    finish("client-cache")


if __name__ == "__main__":
    main()
