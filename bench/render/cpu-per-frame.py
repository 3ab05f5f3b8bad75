#!/usr/bin/env python3
"""CPU seconds per frame of a benchmark command, robust to a loaded machine.

Runs the command twice, with N1 and N2 frames (the command line's {frames}
is replaced), and takes (cpu(N2) - cpu(N1)) / (N2 - N1) from the children's
user + system time: set-up (mesh parsing, BVH build, warm-up) cancels out,
and time spent waiting for a CPU that other processes hold is not counted.
Prints the best of ROUNDS such differences (the least disturbed).

usage: cpu-per-frame.py N1 N2 ROUNDS -- command args... ({frames} in args)
"""
import resource
import subprocess
import sys


def cpu_of(cmd):
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main():
    n1, n2, rounds = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
    cmd = sys.argv[sys.argv.index("--") + 1:]
    best = None
    for _ in range(rounds):
        c1 = cpu_of([a.replace("{frames}", str(n1)) for a in cmd])
        c2 = cpu_of([a.replace("{frames}", str(n2)) for a in cmd])
        per = (c2 - c1) / (n2 - n1)
        best = per if best is None else min(best, per)
    print("%.6f" % best)


if __name__ == "__main__":
    main()
