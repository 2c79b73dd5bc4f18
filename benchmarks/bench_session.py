"""Real-time factor of full headless sessions (simulated seconds per wall second).

    python benchmarks/bench_session.py [--seeds 3] [--mode m1] [--tasks arch,horse] [--set k=v]
    python benchmarks/bench_session.py --seeds 2 --against REF       # beside a reference commit
    python benchmarks/bench_session.py --seeds 2 --against-set robot.ik_solver=dls   # beside a setting

Pins itself to one CPU core, runs one full session per task and seed (until the
operator is done or the timeout), and prints the median real-time factor per task
beside the 10x target. The sessions go seed by seed across the tasks (``--order
interleaved``, the default since session 29), so a slow spell of the host does not hold all of
one task's seeds; ``--order blocked`` runs each task's seeds back to back, as before. Sessions
write to a temporary folder. One untimed 1 s session of the first task runs first
(``--no-warm-up`` skips it), so that no timed session pays the process's one-time costs.

Before every session a *host probe* is timed (since session 29; ``--no-probe`` skips it): the fastest
of three runs of a fixed 13 ms of work like a session's (a bare pybullet scene of one Panda, 240
steps, and a Python loop).
The code is the same all run long, so a slower probe means a slower host. The table gives each
task's median probe, and the end lists the sessions run after a probe over 1.25x the run's fastest
(a slow spell) and the sessions under 10x that were not.

``--against REF`` also runs the same sessions on the code of git commit ``REF`` (``git
archive`` of it in a temporary folder, imported through ``PYTHONPATH``), side by side in
the same run: with two cores or more, this checkout on one core and the reference on
another at the same time, then the cores swapped; with one core, one after the other in
the order this, reference, reference, this. Each task's figure is then the median over both
passes. The machine's speed drifts by 10-20 % within an hour here, so only figures from
the same run compare. ``--against-set KEY=VALUE`` (repeatable) does the same with this
checkout on both sides, the reference side with those config overrides.
"""

from __future__ import annotations

import argparse
import gc
import io
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SLOW_PROBE = 1.25  # a probe this much slower than the run's fastest marks a slow spell of the host


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--mode", default="m1")
    ap.add_argument("--tasks", default=None, help="comma-separated (default: every task of at most 5 blocks)")
    ap.add_argument("--set", action="append", default=[], help="config override key=value (repeatable)")
    ap.add_argument("--against", metavar="REF", default=None,
                    help="also run the code of this git commit, side by side in the same run")
    ap.add_argument("--against-set", metavar="KEY=VALUE", action="append", default=[],
                    help="also run this checkout with these config overrides (repeatable), side by side in "
                    "the same run, as --against does for a commit")
    ap.add_argument("--code", type=Path, default=None, help=argparse.SUPPRESS)  # worker: the tree to import
    ap.add_argument("--core", type=int, default=None, help=argparse.SUPPRESS)  # worker: the core to pin to
    ap.add_argument("--json", type=Path, default=None, help="also write the per-session figures to this file")
    ap.add_argument("--no-probe", action="store_true",
                    help="do not time the host probe (a bare pybullet scene and a Python loop, about 13 ms, three times) before "
                    "each session")
    ap.add_argument("--order", choices=("interleaved", "blocked"), default="interleaved",
                    help="interleaved (default): every task's seed 0, then every task's seed 1, ...; blocked: all "
                    "seeds of one task, then the next (before session 29). Interleaved, a slow spell of the host "
                    "falls on one seed of several tasks, which each task's median filters")
    ap.add_argument("--no-warm-up", action="store_true",
                    help="time the process's first session too (by default one 1 s session of the first task runs "
                    "untimed first, so that no timed session pays the process's one-time costs)")
    return ap


class _HostProbe:
    """A fixed piece of work like a session's, timed before every session: a bare pybullet scene
    (the table and one Panda holding its home posture, 240 steps at 240 Hz) and a pure-Python
    loop. The code never changes during a run, so when the probe takes longer, the host is slower
    (this machine has slow spells of seconds to minutes), and the session timed after it ran in
    one."""

    def __init__(self) -> None:
        import pybullet as p
        import pybullet_data

        self.p = p
        self.cid = p.connect(p.DIRECT)
        kw = {"physicsClientId": self.cid}
        p.setGravity(0, 0, -9.81, **kw)
        p.setTimeStep(1 / 240, **kw)
        p.setPhysicsEngineParameter(numSolverIterations=20, deterministicOverlappingPairs=1, **kw)
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.8, 0.6, 0.025], **kw)
        p.createMultiBody(0, col, -1, [0, 0.3, -0.025], **kw)
        body = p.loadURDF(os.path.join(pybullet_data.getDataPath(), "franka_panda", "panda.urdf"), [0.4, 0, 0],
                          useFixedBase=True, flags=p.URDF_IGNORE_VISUAL_SHAPES, **kw)
        # benchmarks/bench_scene.py's posture; the figures in docs/benchmarks.md (session 29) are with it
        for j, q in enumerate([0.0, -0.5, 0.0, -2.2, 0.0, 1.8, 0.785]):
            p.resetJointState(body, j, q, **kw)
            p.setJointMotorControl2(body, j, p.POSITION_CONTROL, targetPosition=q, force=87, **kw)
        self.run()  # settle

    def run(self) -> float:
        """Milliseconds the probe took (with the garbage collector off, so that a collection of the
        process's objects, which the sessions leave behind, is not timed as the host's speed)."""
        gc_was_on = gc.isenabled()
        gc.disable()
        try:
            t0 = time.perf_counter()
            for _ in range(240):
                self.p.stepSimulation(physicsClientId=self.cid)
            acc = 0.0
            for i in range(60000):
                acc += (i % 7) * 0.5
            return 1e3 * (time.perf_counter() - t0)
        finally:
            if gc_was_on:
                gc.enable()


def _run(args: argparse.Namespace) -> dict[str, list[tuple[float, float]]]:
    """Run the sessions on this process's code; prints a table, returns task -> [(rtf, sim s)]."""
    code = args.code.resolve() if args.code is not None else ROOT
    if args.code is None:
        sys.path.insert(0, str(ROOT))
    from subta.config.loader import load_config
    from subta.plugins.manager import get_manager
    from subta.session.runner import run_session
    from subta.tasks.library import TaskLibrary

    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if hasattr(os, "sched_setaffinity") and cores:
        os.sched_setaffinity(0, {args.core if args.core is not None else cores[0]})
    lib = TaskLibrary()
    tasks = args.tasks.split(",") if args.tasks else [n for n in lib.names() if lib.get(n).n_blocks <= 5]
    cfg = code / "configs" / f"{args.mode}.yaml"
    print(f"one core, mode {args.mode}, {args.seeds} seeds per task, code {code}; target >= 10x real time", flush=True)
    print(f"{'task':14s} {'median RTF':>10s} {'min':>6s} {'max':>6s} {'sim s (median)':>15s} {'probe ms (med)':>14s}",
          flush=True)
    probe = None if args.no_probe else _HostProbe()
    out: dict[str, list[tuple[float, float]]] = {}
    all_rtf = []
    with tempfile.TemporaryDirectory() as tmp:
        if not args.no_warm_up and tasks:
            # The first session of a process pays one-time costs (imports on first use, pybullet's
            # file caches, the first Parquet part), which weigh most in a short session. It runs
            # untimed, so every timed session is measured alike.
            rc = load_config(cfg, [*args.set, "timeout_s=1"], {"task": tasks[0], "seed": 0, "output": f"{tmp}/warm-up"})
            run_session(rc, get_manager())
        # interleaved: seed 0 of every task, then seed 1 of every task, ...; blocked: every seed of
        # the first task, then of the next. The host has slow spells of some tens of seconds (the
        # same arch sessions ran at 9.5x and 15.3x a few minutes apart, session 29); in blocked
        # order one spell can hold all of a task's seeds, and the median cannot filter it.
        if args.order == "interleaved":
            order = [(task, seed) for seed in range(args.seeds) for task in tasks]
        else:
            order = [(task, seed) for task in tasks for seed in range(args.seeds)]
        last = {task: i for i, (task, _seed) in enumerate(order)}  # a task's row prints after its last session
        got: dict[str, list[tuple[float, float]]] = {task: [] for task in tasks}
        probes: list[tuple[str, int, float, float]] = []  # task, seed, probe ms, rtf
        for i, (task, seed) in enumerate(order):
            rc = load_config(cfg, args.set, {"task": task, "seed": seed, "output": f"{tmp}/{task}-{seed}"})
            # the fastest of three: one hiccup is not a spell
            probe_ms = min(probe.run() for _ in range(3)) if probe is not None else float("nan")
            t0 = time.perf_counter()
            res = run_session(rc, get_manager())
            wall = time.perf_counter() - t0
            got[task].append((res.metrics["time_s"] / wall, res.metrics["time_s"]))
            probes.append((task, seed, probe_ms, got[task][-1][0]))
            if i == last[task]:
                rtfs, sims = [r for r, _ in got[task]], [s for _, s in got[task]]
                all_rtf += rtfs
                out[task] = got[task]
                pm = f"{statistics.median(pr for t, _s, pr, _r in probes if t == task):14.1f}" if probe else f"{'-':>14s}"
                print(f"{task:14s} {statistics.median(rtfs):10.1f} {min(rtfs):6.1f} {max(rtfs):6.1f} "
                      f"{statistics.median(sims):15.1f} {pm}", flush=True)
    print(f"{'all':14s} {statistics.median(all_rtf):10.1f} {min(all_rtf):6.1f} {max(all_rtf):6.1f}", flush=True)
    if probe is not None and probes:
        best = min(pr for _t, _s, pr, _r in probes)
        slow = [(t, sd, pr, r) for t, sd, pr, r in probes if pr > SLOW_PROBE * best]
        print(f"host probe: {best:.1f} ms at the fastest; {len(slow)} of {len(probes)} sessions ran after a probe "
              f"over {SLOW_PROBE:.2f}x that (a slow spell of the host)"
              + (":" if slow else ""), flush=True)
        for t, sd, pr, r in slow:
            print(f"  {t} seed {sd}: probe {pr:.1f} ms ({pr / best:.2f}x), {r:.1f}x real time", flush=True)
        normal = {t: [r for tt, _sd, pr, r in probes if tt == t and pr <= SLOW_PROBE * best] for t in out}
        print("median RTF over the sessions at the host's normal speed: " + ", ".join(
            f"{t} {statistics.median(v):.1f}" if v else f"{t} -" for t, v in normal.items()), flush=True)
        under = [(t, sd, pr, r) for t, sd, pr, r in probes if r < 10.0 and pr <= SLOW_PROBE * best]
        print(f"sessions under 10x after a probe at normal speed: {len(under)}"
              + "".join(f"\n  {t} seed {sd}: probe {pr:.1f} ms, {r:.1f}x" for t, sd, pr, r in under), flush=True)
    return out


def _export(ref: str, dest: Path) -> str:
    """Extract commit ``ref`` of this repository into ``dest``; returns its full hash."""
    try:
        sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--verify", f"{ref}^{{commit}}"], check=True,
                             capture_output=True, text=True).stdout.strip()
        data = subprocess.run(["git", "-C", str(ROOT), "archive", "--format=tar", sha], check=True,
                              capture_output=True).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        err = getattr(exc, "stderr", b"") or b""
        msg = err.decode(errors="replace").strip() if isinstance(err, bytes) else str(err).strip()
        print(f"error: --against {ref}: not a commit of {ROOT} ({msg or exc})", file=sys.stderr)
        raise SystemExit(2) from None
    with tarfile.open(fileobj=io.BytesIO(data)) as tar:
        try:
            tar.extractall(dest, filter="data")
        except TypeError:  # pragma: no cover - Python without extraction filters
            tar.extractall(dest)  # noqa: S202 - our own repository's archive
    return sha


def _compare(args: argparse.Namespace) -> int:
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else [0]
    with tempfile.TemporaryDirectory() as tmp:
        extra: dict[str, list[str]] = {"this": [], "ref": []}
        if args.against is not None:
            ref_dir = Path(tmp) / "ref"
            sha = _export(args.against, ref_dir)
            label = args.against
        else:  # --against-set: this checkout beside itself with the overrides
            ref_dir, sha = ROOT, "this checkout with " + " ".join(args.against_set)
            label = " ".join(args.against_set)
            for kv in args.against_set:
                extra["ref"] += ["--set", kv]
        trees = {"this": ROOT, "ref": ref_dir}
        # the workers' own tables are not shown, so they time no probe
        common = ["--seeds", str(args.seeds), "--mode", args.mode, "--order", args.order, "--no-probe"] + (
            ["--no-warm-up"] if args.no_warm_up else [])
        if args.tasks:
            common += ["--tasks", args.tasks]
        for s in args.set:
            common += ["--set", s]
        if len(cores) >= 2:
            passes = [[("this", cores[0]), ("ref", cores[1])], [("this", cores[1]), ("ref", cores[0])]]
        else:
            passes = [[("this", cores[0])], [("ref", cores[0])], [("ref", cores[0])], [("this", cores[0])]]
        results: dict[str, dict[str, list]] = {"this": {}, "ref": {}}
        per_pass: list[tuple[str, int, float]] = []
        what = f"{args.against} ({sha[:12]})" if args.against is not None else sha
        print(f"this checkout ({ROOT}) against {what}, {len(passes)} passes", flush=True)
        for k, group in enumerate(passes, 1):
            t0 = time.time()
            procs = []
            for name, core in group:
                jf = Path(tmp) / f"pass{k}-{name}.json"
                log = (Path(tmp) / f"pass{k}-{name}.log").open("w")
                env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(trees[name]), str(trees[name] / "plugins")]))
                cmd = [sys.executable, str(Path(__file__).resolve()), *common, *extra[name], "--code", str(trees[name]),
                       "--core", str(core), "--json", str(jf)]
                procs.append((name, core, jf, log, subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)))
            for name, core, jf, log, proc in procs:
                rc = proc.wait()
                log.close()
                if rc != 0:
                    print(Path(log.name).read_text()[-3000:], file=sys.stderr)
                    print(f"error: the {name} run of pass {k} failed (exit {rc})", file=sys.stderr)
                    return 1
                got = json.loads(jf.read_text())
                for task, rows in got.items():
                    results[name].setdefault(task, []).extend(rows)
                allr = [r for rows in got.values() for r, _s in rows]
                per_pass.append((name, core, statistics.median(allr)))
            print(f"pass {k}/{len(passes)} done in {time.time() - t0:.0f} s: "
                  + ", ".join(f"{n} on core {c}" for n, c in group), flush=True)
    print()
    print(f"| task | this: median RTF (min-max) | {label}: median RTF (min-max) | sim s this / ref |")
    print("|---|---|---|---|")
    every: dict[str, list[float]] = {"this": [], "ref": []}
    for task in results["this"]:
        cells = []
        for name in ("this", "ref"):
            rows = results[name].get(task, [])
            r = [x for x, _ in rows]
            every[name] += r
            cells.append(f"{statistics.median(r):.1f} ({min(r):.1f}-{max(r):.1f})" if r else "-")
        sims = [statistics.median([s for _, s in results[n].get(task, [(0, 0)])]) for n in ("this", "ref")]
        cells.append(f"{sims[0]:.1f} / {sims[1]:.1f}")
        print(f"| {task} | " + " | ".join(cells) + " |")
    print("| all | " + " | ".join(f"**{statistics.median(every[n]):.1f}** ({min(every[n]):.1f}-{max(every[n]):.1f})"
                                 for n in ("this", "ref")) + " | |")
    print()
    for name, core, med in per_pass:
        print(f"  {name} on core {core}: median {med:.1f}x")
    print("target: >= 10x real time per task")
    if args.json:
        args.json.write_text(json.dumps({"ref": sha, "this": results["this"], "against": results["ref"]}, indent=1))
    return 0


def main() -> int:
    ap = _parser()
    args = ap.parse_args()
    if args.seeds < 1:
        ap.error("--seeds must be at least 1")
    if (args.against is not None or args.against_set) and args.code is not None:
        ap.error("--against and --against-set run their own workers; give them without --code")
    if args.against is not None and args.against_set:
        ap.error("give --against or --against-set, not both")
    for kv in args.against_set:
        if "=" not in kv:
            ap.error(f"--against-set: expected KEY=VALUE, got {kv!r}")
    if args.against is not None or args.against_set:
        return _compare(args)
    out = _run(args)
    if args.json:
        args.json.write_text(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
