#!/usr/bin/env python3
"""Whole-process timings, interleaved: `interleave.py RUNS CMD1 -- CMD2 -- ...`.

Runs each command once per round, RUNS rounds after 5 warm-up rounds, and
prints each command's median, mean, 10th and 90th percentile wall time in
ms. On a shared or virtual machine whose speed drifts from minute to minute,
taking the commands in turn compares them under the same conditions, which
back-to-back batches (hyperfine's way) do not. Standard output goes to
/dev/null; commands are started with posix_spawn, no shell.

Example: benches/interleave.py 150 ./old layers benchy.stl -- ./new layers benchy.stl
"""
import os
import shutil
import statistics
import sys
import time


def main() -> None:
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    runs = int(sys.argv[1])
    cmds, cur = [], []
    for a in sys.argv[2:]:
        if a == "--":
            cmds.append(cur)
            cur = []
        else:
            cur.append(a)
    cmds.append(cur)
    devnull = os.open(os.devnull, os.O_WRONLY)
    times = [[] for _ in cmds]
    paths = [shutil.which(c[0]) or c[0] for c in cmds]
    for r in range(runs + 5):
        for i, c in enumerate(cmds):
            t0 = time.perf_counter()
            pid = os.posix_spawn(paths[i], c, os.environ, file_actions=[(os.POSIX_SPAWN_DUP2, devnull, 1)])
            os.waitpid(pid, 0)
            if r >= 5:
                times[i].append((time.perf_counter() - t0) * 1e3)
    for c, t in zip(cmds, times):
        t.sort()
        print(
            f"median {statistics.median(t):7.2f}  mean {statistics.mean(t):7.2f}  "
            f"p10 {t[len(t) // 10]:7.2f}  p90 {t[len(t) * 9 // 10]:7.2f} ms  {' '.join(c)}"
        )


if __name__ == "__main__":
    main()
