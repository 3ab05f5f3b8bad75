#!/usr/bin/python3
"""bench/tradeoff/image-trade.py: the image-level trade (issue #14 goal 6).

Relative error of a whole image against a converged reference, as a
function of the CPU time spent on it, for the three settings a user
chooses together: samples per pixel, resolution and evaluator. Two
scenes: `path` (femur-matte.json, path integrator, max depth 4: indirect
light is the noise) and `direct` (femur-area.json, direct integrator with
a rectangular area light: soft shadows and highlights sampled per pixel).

    image-trade.py --build build-rel --out DIR reference
        the converged references (exact evaluator, analytic normalization,
        REF_WIDTH x REF_HEIGHT, two halves of REF_SPP at seeds 1 and 2):
        heavy, not timed, run it niced
    image-trade.py --build build-rel --out DIR sweep [--part K/N]
        every configuration (width x spp x evaluator, seed 1), rendered
        once and timed; part K of N of the list (under the bench lock,
        pieces of a few minutes); results appended to DIR/results.jsonl
    image-trade.py --out DIR report [--md FILE --img DIR]
        plots (PNG) and the Markdown tables from DIR/results.jsonl

Error: relative RMSE over the beauty RGB, sqrt(sum (a - r)^2 / sum r^2),
of the image upscaled to the reference's resolution (bilinear, pixel
centres aligned) when it was rendered smaller: what a viewer shown the
smaller render at full size sees. Deterministic (fixed seed; the
daemon's renders are bit-identical across runs and thread counts). The
reference's own noise is estimated from its two halves (half their
relative RMSE is that of their mean, for independent halves) and given
with the results: errors near it are not resolved.

CPU time: the daemon's CPU time during the render (utime + stime of
/proc/PID/stat: every thread, the render's tile threads and the EXR
encoder's included), so the load of the machine changes it less than
wall time would; a render is repeated until it has used MIN_CPU_S (the
figure has one clock tick of resolution) and the mean taken; upload is
excluded (the geometry is cached before the timing), EXR encoding
included (the daemon does it). The load average is written with every
result.
"""

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))

SCENES = {
    # name: (scene file, integrator, max_depth)
    "path": (os.path.join(HERE, "scenes", "femur-matte.json"), "path", 4),
    "direct": (os.path.join(HERE, "image-scenes", "femur-area.json"), "direct", 0),
}
REF_WIDTH, REF_HEIGHT = 640, 320
REF_SPP = {"path": 1024, "direct": 2048}
WIDTHS = [160, 320, 640]
SPPS = [1, 2, 4, 8, 16, 32, 64, 128]
EVALUATORS = ["exact", "cs16-paper", "cs4", "schlick"]
NORMALIZATION = "analytic"
# Error needs (relative RMSE) and CPU budgets (s) of the table.
NEEDS = [("preview", 0.10), ("report figure", 0.03), ("reference image", 0.01)]
BUDGETS = [0.05, 0.2, 1.0, 5.0]


def loadavg():
    return " ".join(open("/proc/loadavg").read().split()[:3])


class Daemon:
    def __init__(self, build):
        self.tmp = tempfile.mkdtemp(prefix="brdfd-imagetrade-")
        self.sock = os.path.join(self.tmp, "brdfd.sock")
        conf = os.path.join(self.tmp, "brdfd.conf")
        with open(conf, "w") as f:
            f.write("max_spp = 4096\nmax_time_budget_ms = 3600000\n")
        log = open(os.path.join(self.tmp, "brdfd.log"), "ab")
        self.proc = subprocess.Popen([os.path.join(build, "daemon", "brdfd"), "--config", conf,
                                      "--socket", self.sock, "--log-level", "warning"],
                                     stdout=log, stderr=log)
        for _ in range(600):
            if os.path.exists(self.sock) or self.proc.poll() is not None:
                break
            time.sleep(0.1)
        if not os.path.exists(self.sock):
            sys.exit("brdfd did not start (%s/brdfd.log)" % self.tmp)

    def cpu_s(self):
        """The daemon's CPU time, all threads, the ended ones too (a render's
        tile threads and the EXR encoder's end with it): utime + stime of
        /proc/PID/stat, which the kernel derives from its ns runtime; one
        clock tick (10 ms) of resolution, so renders are repeated (render())."""
        with open("/proc/%d/stat" % self.proc.pid) as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def stop(self):
        self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(60)
        shutil.rmtree(self.tmp, ignore_errors=True)


def setup(build):
    os.environ["BRDFCTL"] = os.path.join(build, "client", "brdfctl")
    sys.path.insert(0, os.path.join(build, "client", "python"))
    import brdfd
    return brdfd


def scene_for(brdfd, name, width, spp, evaluator, seed):
    path, integ, depth = SCENES[name]
    sc = brdfd.Scene.load(path)
    sc.camera.width, sc.camera.height = width, width * REF_HEIGHT // REF_WIDTH
    sc.integrator, sc.spp, sc.seed = integ, spp, seed
    if depth:
        sc.max_depth = depth
    sc.evaluator, sc.normalization = evaluator, NORMALIZATION
    sc.pixel_format = "float"
    return sc


MIN_CPU_S = 0.15  # a timing repeats a render until this much CPU time (<= 7% tick error)


def render(client, d, sc, timed=True):
    """The beauty RGB, the CPU and wall time per render (the mean over
    repeats of the same render until MIN_CPU_S), and the last report."""
    up = client.upload(sc)  # cached after the first: not timed
    c0, w0 = d.cpu_s(), time.perf_counter()
    reps = 0
    img = None
    while True:
        r = client.render(up.scene_id, settings=sc)
        reps += 1
        if img is None:
            img = r.layers["beauty"][:, :, :3].astype(np.float64)
        cpu = d.cpu_s() - c0
        if not timed or cpu >= MIN_CPU_S or reps >= 400:
            break
    return img, cpu / reps, (time.perf_counter() - w0) / reps, r.report, reps


def upscale(img, h, w):
    """Bilinear, pixel centres aligned, clamped at the edges."""
    ih, iw = img.shape[:2]
    if (ih, iw) == (h, w):
        return img
    ys = np.clip((np.arange(h) + 0.5) * ih / h - 0.5, 0, ih - 1)
    xs = np.clip((np.arange(w) + 0.5) * iw / w - 0.5, 0, iw - 1)
    y0 = np.floor(ys).astype(int); x0 = np.floor(xs).astype(int)
    y1 = np.minimum(y0 + 1, ih - 1); x1 = np.minimum(x0 + 1, iw - 1)
    fy = (ys - y0)[:, None, None]; fx = (xs - x0)[None, :, None]
    top = img[y0][:, x0] * (1 - fx) + img[y0][:, x1] * fx
    bot = img[y1][:, x0] * (1 - fx) + img[y1][:, x1] * fx
    return top * (1 - fy) + bot * fy


def rel_rmse(a, r):
    return float(math.sqrt(np.sum((a - r) ** 2) / np.sum(r ** 2)))


def cmd_reference(a):
    """Renders seeds 1..2 * a.halves at REF_SPP / 2 each (those already
    rendered are kept) and writes their mean as the reference; its noise
    is half the relative RMSE between the means of the odd and the even
    seeds (independent halves)."""
    brdfd = setup(a.build)
    d = Daemon(a.build)
    try:
        with brdfd.Client(d.sock, timeout=3600) as c:
            for name in a.scene or list(SCENES):
                imgs = []
                for seed in range(1, 2 * a.halves + 1):
                    f = os.path.join(a.out, "ref-%s-seed%d.npy" % (name, seed))
                    if not os.path.exists(f):
                        sc = scene_for(brdfd, name, REF_WIDTH, REF_SPP[name] // 2, "exact", seed)
                        img, cpu, wall, _, _ = render(c, d, sc, timed=False)
                        np.save(f, img)
                        print("reference %s seed %d: %d spp, %.1f s CPU, %.1f s wall, load %s"
                              % (name, seed, sc.spp, cpu, wall, loadavg()), flush=True)
                    imgs.append(np.load(f))
                ref = sum(imgs) / len(imgs)
                noise = rel_rmse(sum(imgs[0::2]) / len(imgs[0::2]),
                                 sum(imgs[1::2]) / len(imgs[1::2])) / 2
                np.save(os.path.join(a.out, "ref-%s.npy" % name), ref)
                with open(os.path.join(a.out, "ref-%s.json" % name), "w") as f:
                    json.dump({"scene": name, "spp": REF_SPP[name] // 2 * len(imgs),
                               "width": REF_WIDTH, "height": REF_HEIGHT, "noise_rel_rmse": noise,
                               "finite": bool(np.isfinite(ref).all())}, f)
                print("reference %s: %d spp, noise (rel RMSE of the mean) %.4g"
                      % (name, REF_SPP[name] // 2 * len(imgs), noise), flush=True)
    finally:
        d.stop()


# The direct scene's area light needs more samples than SPPS reach for a
# report figure: these too, for two evaluators and the two larger widths.
EXTRA = {"direct": ([256, 512, 1024], ["exact", "cs16-paper"], [320, 640])}


def configs(scenes):
    out = [(n, w, s, e) for n in scenes for e in EVALUATORS for w in WIDTHS for s in SPPS]
    for n in scenes:
        spps, evs, widths = EXTRA.get(n, ([], [], []))
        out += [(n, w, s, e) for e in evs for w in widths for s in spps]
    return out


def cmd_sweep(a):
    brdfd = setup(a.build)
    k, n = (int(x) for x in a.part.split("/"))
    scenes = a.scene or list(SCENES)
    todo = configs(scenes)[k - 1::n]
    done = set()
    res_path = os.path.join(a.out, "results.jsonl")
    if os.path.exists(res_path):
        for line in open(res_path):
            r = json.loads(line)
            done.add((r["scene"], r["width"], r["spp"], r["evaluator"]))
    refs = {nm: np.load(os.path.join(a.out, "ref-%s.npy" % nm)) for nm in scenes}
    d = Daemon(a.build)
    try:
        with brdfd.Client(d.sock, timeout=3600) as c, open(res_path, "a") as out:
            for nm in scenes:  # warm: geometry cached, Embree built, pages touched
                render(c, d, scene_for(brdfd, nm, 160, 1, "exact", 1), timed=False)
            for cfg in todo:
                if cfg in done:
                    continue
                nm, w, s, e = cfg
                sc = scene_for(brdfd, nm, w, s, e, 1)
                img, cpu, wall, rep, reps = render(c, d, sc)
                ref = refs[nm]
                np.save(os.path.join(a.out, "img-%s-%d-%d-%s.npy" % cfg), img.astype(np.float32))
                err = rel_rmse(upscale(img, *ref.shape[:2]), ref)
                row = {"scene": nm, "width": w, "height": sc.camera.height, "spp": s,
                       "evaluator": e, "cpu_s": cpu, "wall_s": wall, "reps": reps,
                       "render_s": rep.render_usec / 1e6, "rel_rmse": err,
                       "finite": bool(np.isfinite(img).all()), "load": loadavg(),
                       "utc": time.strftime("%H:%M:%S", time.gmtime())}
                out.write(json.dumps(row) + "\n")
                out.flush()
                print("%-6s %4d px %4d spp %-10s %8.3f s CPU  err %.4g  load %s"
                      % (nm, w, s, e, cpu, err, row["load"]), flush=True)
    finally:
        d.stop()


def setting(r):
    return "%dx%d, %d spp, %s" % (r["width"], r["height"], r["spp"], r["evaluator"])


def pareto(rows):
    """Rows not beaten in both CPU time and error, by CPU time."""
    front, best = [], math.inf
    for r in sorted(rows, key=lambda r: (r["cpu_s"], r["rel_rmse"])):
        if r["rel_rmse"] < best:
            front.append(r)
            best = r["rel_rmse"]
    return front


def cmd_report(a):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(line) for line in open(os.path.join(a.out, "results.jsonl"))]
    refs = {nm: json.load(open(os.path.join(a.out, "ref-%s.json" % nm))) for nm in SCENES
            if os.path.exists(os.path.join(a.out, "ref-%s.json" % nm))}
    rows = [r for r in rows if r["scene"] in refs]
    # Errors against the reference as it is now (it may have more seeds
    # than when the sweep ran): from the images the sweep kept.
    ref_img = {nm: np.load(os.path.join(a.out, "ref-%s.npy" % nm)) for nm in refs}
    for r in rows:
        f = os.path.join(a.out, "img-%s-%d-%d-%s.npy" % (r["scene"], r["width"], r["spp"],
                                                          r["evaluator"]))
        if os.path.exists(f):
            ref = ref_img[r["scene"]]
            img = np.load(f).astype(np.float64)
            r["rel_rmse"] = rel_rmse(upscale(img, *ref.shape[:2]), ref)
            r["finite"] = r["finite"] and bool(np.isfinite(img).all())
    img_dir = a.img or a.out
    os.makedirs(img_dir, exist_ok=True)
    md = []
    utc = sorted(r["utc"] for r in rows)
    md.append("Measured %s, %s-%s UTC (the sweep), on this machine (2 cores, shared)%s.\n"
              % (time.strftime("%Y-%m-%d", time.gmtime(os.path.getmtime(
                  os.path.join(a.out, "results.jsonl")))), utc[0][:5], utc[-1][:5],
                 "; " + a.note if a.note else ""))
    colors = {160: "tab:blue", 320: "tab:orange", 640: "tab:green"}
    markers = {"exact": "o", "cs16-paper": "s", "cs4": "^", "schlick": "x"}
    for nm in refs:
        rs = [r for r in rows if r["scene"] == nm]
        if not rs:
            continue
        fig, ax = plt.subplots(figsize=(8, 5.5))
        for w in WIDTHS:
            for e in EVALUATORS:
                pts = sorted((r for r in rs if r["width"] == w and r["evaluator"] == e),
                             key=lambda r: r["spp"])
                if not pts:
                    continue
                ax.plot([p["cpu_s"] for p in pts], [p["rel_rmse"] for p in pts],
                        marker=markers[e], color=colors[w], linestyle="-" if e == "exact" else ":",
                        markersize=5, linewidth=1,
                        label="%dx%d %s" % (w, w * REF_HEIGHT // REF_WIDTH, e))
        fr = pareto(rs)
        ax.plot([p["cpu_s"] for p in fr], [p["rel_rmse"] for p in fr], color="black",
                linewidth=2.5, alpha=0.35, label="cheapest for its error (Pareto)")
        ax.axhline(refs[nm]["noise_rel_rmse"], color="grey", linestyle="--", linewidth=1,
                   label="reference's own noise")
        for r in [p for p in rs if p["evaluator"] == "exact" and p["width"] == 640]:
            ax.annotate("%d" % r["spp"], (r["cpu_s"], r["rel_rmse"]), fontsize=7,
                        textcoords="offset points", xytext=(3, 3))
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("daemon CPU time per image (s)")
        ax.set_ylabel("relative RMSE vs %d-spp reference at %dx%d" %
                      (refs[nm]["spp"], REF_WIDTH, REF_HEIGHT))
        ax.set_title("%s: %s, error against CPU time (spp along each curve)"
                     % (nm, os.path.basename(SCENES[nm][0])))
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=6.5, ncol=3, loc="best")
        fig.tight_layout()
        png = os.path.join(img_dir, "image-trade-%s.png" % nm)
        fig.savefig(png, dpi=110)
        plt.close(fig)

        loads = sorted(float(r["load"].split()[0]) for r in rs)
        md.append("### %s (%s, %s integrator)\n" % (nm, os.path.basename(SCENES[nm][0]),
                                                     SCENES[nm][1]))
        md.append("Reference: exact/%s, %dx%d, %d spp (seeds 1, 2, ... of REF_SPP / 2 each); its own "
                  "noise, rel RMSE %.3g, is the floor below which errors are not resolved. "
                  "%d configurations; load average (1 min) during the timing %.1f-%.1f.\n"
                  % (NORMALIZATION, REF_WIDTH, REF_HEIGHT, refs[nm]["spp"],
                     refs[nm]["noise_rel_rmse"], len(rs), loads[0], loads[-1]))
        md.append("![image trade %s](report/image-trade-%s.png)\n" % (nm, nm))
        md.append("Cheapest setting for an error need within a CPU budget (the cheapest "
                  "configuration whose error is at most the need, if it fits the budget; "
                  "`-`: none measured fits):\n")
        md.append("| need (rel RMSE) | " + " | ".join("<= %g s CPU" % b for b in BUDGETS) + " |")
        md.append("|---|" + "---|" * len(BUDGETS))
        for need, lim in NEEDS:
            ok = sorted((r for r in rs if r["rel_rmse"] <= lim), key=lambda r: r["cpu_s"])
            cells = []
            for b in BUDGETS:
                fit = [r for r in ok if r["cpu_s"] <= b]
                cells.append("%s: %.3g s, %.3g" % (setting(fit[0]), fit[0]["cpu_s"],
                                                   fit[0]["rel_rmse"]) if fit else "-")
            md.append("| %s (<= %g) | %s |" % (need, lim, " | ".join(cells)))
        md.append("\nLowest error within a CPU budget:\n")
        md.append("| budget | setting | CPU | rel RMSE |")
        md.append("|---|---|---|---|")
        for b in BUDGETS:
            fit = [r for r in rs if r["cpu_s"] <= b]
            if fit:
                r = min(fit, key=lambda r: r["rel_rmse"])
                md.append("| <= %g s | %s | %.3g s | %.3g |" % (b, setting(r), r["cpu_s"],
                                                               r["rel_rmse"]))
            else:
                md.append("| <= %g s | - | | |" % b)
        md.append("\nThe cheapest configurations for their error (Pareto front):\n")
        md.append("| setting | CPU | rel RMSE |")
        md.append("|---|---|---|")
        for r in pareto(rs):
            md.append("| %s | %.3g s | %.3g |" % (setting(r), r["cpu_s"], r["rel_rmse"]))
        md.append("\nSame resolution and samples, the evaluator alone (640x320): CPU time of "
                  "each evaluator relative to exact, and its error:\n")
        md.append("| spp | " + " | ".join(EVALUATORS) + " |")
        md.append("|---|" + "---|" * len(EVALUATORS))
        for s in sorted({r["spp"] for r in rs}):
            by = {r["evaluator"]: r for r in rs if r["width"] == 640 and r["spp"] == s}
            if "exact" not in by:
                continue
            md.append("| %d | %s |" % (s, " | ".join(
                "%.2fx, %.3g" % (by[e]["cpu_s"] / by["exact"]["cpu_s"], by[e]["rel_rmse"])
                if e in by else "-" for e in EVALUATORS)))
        md.append("")
    text = "\n".join(md) + "\n"
    if a.md:
        with open(a.md, "w") as f:
            f.write(text)
    else:
        sys.stdout.write(text)
    bad = [r for r in rows if not r["finite"] or not math.isfinite(r["rel_rmse"])]
    if bad:
        sys.exit("non-finite images or errors: %s" % bad[:3])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--build", default=os.path.join(ROOT, "build-rel"))
    ap.add_argument("--out", required=True, help="folder of the references and results")
    ap.add_argument("--part", default="1/1", help="K/N: part K of N of the sweep")
    ap.add_argument("--scene", action="append", choices=list(SCENES),
                    help="sweep only this scene (repeatable)")
    ap.add_argument("--halves", type=int, default=1,
                    help="reference: 2 x HALVES seeds of REF_SPP / 2 samples")
    ap.add_argument("--md", help="write the Markdown here (report)")
    ap.add_argument("--note", help="a sentence about the build measured (report)")
    ap.add_argument("--img", help="folder of the PNG plots (report; default --out)")
    ap.add_argument("what", choices=["reference", "sweep", "report"])
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    {"reference": cmd_reference, "sweep": cmd_sweep, "report": cmd_report}[a.what](a)


if __name__ == "__main__":
    main()
