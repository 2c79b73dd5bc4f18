"""The ``subta`` command line. User errors end here: message, exit code 2."""

from __future__ import annotations

import argparse
import json
import sys
import traceback
from pathlib import Path

from subta.errors import EXIT_USER_ERROR, UserError

__all__ = ["main", "build_parser"]


def _lib(args):
    from subta.plugins.manager import get_manager
    from subta.tasks.library import TaskLibrary

    return TaskLibrary(dirs=[Path(d) for d in (args.tasks_dir or [])] + get_manager().task_dirs())


# --- tasks ----------------------------------------------------------------------------


def cmd_tasks_list(args) -> int:
    from subta.tasks.library import task_overlap

    lib = _lib(args)
    tasks, bad = [], []
    for name in lib.names():
        try:
            tasks.append(lib.get(name))
        except UserError as exc:
            bad.append((name, exc))
    overlap = task_overlap(tasks)
    rows = [("task", "blocks", "goals", "contains", "description")]
    for t in tasks:
        rows.append((t.name, str(t.n_blocks), str(len(t.goals)), ", ".join(overlap[t.name][1:]) or "-",
                     t.spec.description[:60]))
    _table(rows)
    for name, exc in bad:
        print(f"\n{name}: INVALID\n{exc.render()}", file=sys.stderr)
    return EXIT_USER_ERROR if bad else 0


def cmd_tasks_show(args) -> int:
    from subta.scene.graph import EDGE_ATTR_NAMES
    from subta.tasks.schema import FRONTS, NEIGHBOR_SIDES, ORIENTATIONS, PARENT_POSITIONS

    task = _lib(args).get(args.name)
    labels = (("-",) + ORIENTATIONS, ("-",) + FRONTS, ("-",) + PARENT_POSITIONS, ("-",) + NEIGHBOR_SIDES)
    print(f"{task.name}: {task.spec.description}\nfile: {task.file}\nblock: {task.size_m} m, "
          f"{task.spec.block.mass_kg} kg, friction {task.spec.block.friction}")
    for goal in task.goals:
        print(f"\ngoal '{goal.name}': {goal.graph.number_of_nodes()} nodes, {goal.graph.number_of_edges()} edges")
        rows = [("node", "orientation", "support", "x_m", "y_m", "z_m")]
        for n, d in goal.graph.nodes(data=True):
            p = d["pose"].position
            rows.append((n, ORIENTATIONS[d["orientation"] - 1], d["support"], f"{p[0]:+.3f}", f"{p[1]:+.3f}",
                         f"{p[2]:+.3f}"))
        _table(rows)
        print()
        rows = [("from", "to", "kind", "attr", *EDGE_ATTR_NAMES)]
        for a, b, d in goal.graph.edges(data=True):
            attr = d["attr"]
            rows.append((a, b, d["kind"], str(list(attr)), *(labels[i][v] for i, v in enumerate(attr))))
        _table(rows)
    return 0


def cmd_tasks_validate(args) -> int:
    from subta.tasks.library import load_task

    failed = 0
    for f in args.files:
        try:
            t = load_task(f)
            print(f"ok  {f}: task '{t.name}', {len(t.goals)} goal(s), {t.n_blocks} blocks")
        except UserError as exc:
            failed += 1
            print(exc.render(), file=sys.stderr)
    return EXIT_USER_ERROR if failed else 0


def cmd_tasks_render(args) -> int:
    from subta.tasks.render import render_task

    task = _lib(args).get(args.name)
    render_task(task, Path(args.output))
    print(f"wrote {args.output}")
    return 0


# --- plugins ---------------------------------------------------------------------------


def cmd_plugins_list(args) -> int:
    from subta.plugins.manager import get_manager

    pm = get_manager()
    rows = [("plugin", "distribution", "components", "hooks")]
    for p in pm.plugins:
        rows.append((p.name, p.distribution, ", ".join(p.components) or "-",
                     ", ".join(h for h in p.hooks if h != "subta_register_components") or "-"))
    _table(rows)
    if args.verbose:
        print()
        rows = [("kind", "name", "plugin", "params", "description")]
        for kind, comps in pm.components.items():
            for name, c in sorted(comps.items()):
                rows.append((kind, name, c.plugin, ", ".join(c.params.model_fields) or "-", c.description[:70]))
        _table(rows)
    for f in pm.failures:
        print(f"\nfailed plugin '{f.name}' ({f.distribution}): {f.reason}", file=sys.stderr)
    return 0


# --- config ------------------------------------------------------------------------------


def cmd_config_show(args) -> int:
    import yaml

    from subta.config.loader import load_config, resolve_components
    from subta.plugins.manager import get_manager

    rc = load_config(args.file, args.set or [])
    resolve_components(rc, get_manager())
    print(yaml.safe_dump(rc.config.model_dump(mode="json", exclude={"extends"}), sort_keys=False), end="")
    return 0


def cmd_config_schema(args) -> int:
    from subta.config.schema import SessionConfig
    from subta.tasks.schema import TaskSpec

    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    for name, model in (("config", SessionConfig), ("task", TaskSpec)):
        path = out / f"subta-{name}.schema.json"
        path.write_text(json.dumps(model.model_json_schema(), indent=2))
        print(f"wrote {path}")
    return 0


def cmd_config_reference(args) -> int:
    from subta.config.reference import config_reference
    from subta.plugins.manager import get_manager

    text = config_reference(get_manager())
    if args.output:
        Path(args.output).write_text(text)
        print(f"wrote {args.output}")
    else:
        print(text, end="")
    return 0


# --- sessions ------------------------------------------------------------------------------


def _progress_bar():
    last = [-1]

    def show(t: float, total: float, info: dict) -> None:
        pct = int(100 * t / total)
        if pct == last[0]:
            return
        last[0] = pct
        filled = pct // 4
        sys.stderr.write(f"\r  [{'#' * filled}{'.' * (25 - filled)}] {t:6.1f}/{total:.0f} s sim  "
                         f"placed {info.get('placed', 0)}")
        sys.stderr.flush()

    return show if sys.stderr.isatty() else None


def session_breakdown(m: dict, events: list[dict]) -> list[str]:
    """What a session's summary shows under its row: each placed block against its goal node
    (the anchor, or its error and whether it counts as correctly placed), the goal nodes left
    without a block, how often blocks were knocked or lost, and the simulated person's repairs,
    failed placements and blocks given up (from ``events.jsonl``)."""
    out: list[str] = []
    per = m.get("per_block") or []
    n_goal = m.get("n_goal")
    if per or n_goal:
        head = f"blocks: {m.get('n_correct', 0)} of {n_goal} correctly placed"
        if m.get("goal"):
            head += f" (goal variant {m['goal']})"
        out.append(head)
        for b in per:
            if b.get("anchor"):
                how = "anchor (defines the frame)"
            else:
                how = f"{b.get('pos_err_m', float('nan')):.3f} m  {b.get('ori_err_deg', float('nan')):5.1f} deg  " + \
                    ("correct" if b.get("correct") else "not correct")
            out.append(f"  {b.get('block', '?'):>6} -> {str(b.get('goal_node', '?')):12s} {how}")
        missing = (n_goal or 0) - len(per)
        if missing > 0:
            out.append(f"  {missing} goal block{'s' if missing != 1 else ''} not placed")
    knocked = m.get("knocked") or []
    lost = m.get("lost_blocks") or []
    if knocked or lost:
        by: dict[str, int] = {}
        for k in knocked:
            by[str(k.get("block"))] = by.get(str(k.get("block")), 0) + 1
        most = ", ".join(f"{b} {n}" for b, n in sorted(by.items(), key=lambda kv: (-kv[1], kv[0])))
        out.append(f"knocked {len(knocked)} time{'s' if len(knocked) != 1 else ''}" + (f" ({most})" if most else "")
                   + f"; lost off the table: {len(lost)}")
    if m.get("plan_not_exact_ticks"):
        out.append(f"planner: the search budget stopped the plan of {m['plan_not_exact_ticks']} ticks (best mapping "
                   "found, not proven optimal; planner.large_task_max_expansions)")
    ops: dict[str, int] = {}
    for e in events:
        if e.get("type") == "operator" and e.get("event") in ("repair", "placement_failed", "abandon_block",
                                                              "give_up_step", "give_up_session"):
            ops[e["event"]] = ops.get(e["event"], 0) + 1
    if ops:
        names = {"repair": ("repair", "repairs"), "placement_failed": ("failed placement", "failed placements"),
                 "abandon_block": ("block abandoned", "blocks abandoned"),
                 "give_up_step": ("step given up", "steps given up"),
                 "give_up_session": ("gave up the session", "gave up the session")}
        out.append("operator: " + ", ".join(f"{n} {names[k][n != 1]}" for k, n in ops.items()))
    return out


def _summary(result) -> None:
    m = result.metrics

    def f(v, fmt):
        return "-" if v is None else format(v, fmt)

    rows = [("task", "mode", "seed", "success", "progress", "time_s", "pos_err_m", "ori_err_deg", "end")]
    rows.append((m["task"], m["mode"], str(m["seed"]), str(m["success"]), f(m["progress"], ".0%"),
                 f(m["time_s"], ".1f"), f(m["pos_err_m"], ".4f"), f(m["ori_err_deg"], ".2f"), m["end_reason"]))
    print()
    _table(rows)
    from subta.errors import UserError
    from subta.session.recorder import read_events

    try:
        events = read_events(result.output_dir)
    except (OSError, UserError):  # the breakdown is a courtesy; the session's files are written
        events = []
    lines = session_breakdown(m, events)
    if lines:
        print()
        print("\n".join(lines))
    rtf = m["time_s"] / result.wall_s if result.wall_s > 0 else float("inf")
    print(f"\n{result.ticks} ticks in {result.wall_s:.1f} s wall ({rtf:.1f}x real time); output: {result.output_dir}")


def cmd_run(args) -> int:
    from subta.config.loader import load_config
    from subta.plugins.manager import get_manager
    from subta.session.runner import run_session

    overrides = {"task": args.task, "mode": args.mode, "seed": args.seed, "output": args.output,
                 "video": True if args.video else None, "realtime": True if args.realtime else None}
    if args.tasks_dir:
        overrides["tasks_dirs"] = list(args.tasks_dir)
    rc = load_config(args.config, args.set or [], overrides)
    result = run_session(rc, get_manager(), progress=_progress_bar())
    _summary(result)
    return 0


def cmd_replay(args) -> int:
    from subta.config.loader import load_config
    from subta.plugins.manager import get_manager
    from subta.session.runner import run_session

    src = Path(args.dir)
    cfg_file = src / "config.json"
    if not cfg_file.exists():
        raise UserError("not a session folder (no config.json)", file=str(src))
    try:
        data = json.loads(cfg_file.read_text())
    except json.JSONDecodeError as exc:
        raise UserError(f"corrupt config.json: {exc.msg}", file=str(cfg_file), line=exc.lineno) from None
    out = Path(args.output) if args.output else src.with_name(src.name + "-replay")
    data["operator"] = {"type": "replay", "recording": str(src)}
    data["output"] = str(out)
    data["video"] = bool(args.video)
    tmp = out / "_replay_config.yaml"
    out.mkdir(parents=True, exist_ok=True)
    import yaml

    tmp.write_text(yaml.safe_dump(data))
    rc = load_config(tmp)
    tmp.unlink()
    result = run_session(rc, get_manager(), progress=_progress_bar())
    _summary(result)
    return 0


def _seed_set(spec: str) -> set[int]:
    """Seeds from ``--only-seeds``: comma-separated seeds and inclusive ranges, e.g. ``0-19,25``."""
    seeds: set[int] = set()
    for part in (x.strip() for x in spec.split(",")):
        lo, sep, hi = part.partition("-")
        try:
            a = int(lo)
            b = int(hi) if sep else a
        except ValueError:
            raise UserError(f"--only-seeds: {part!r} is not a seed or a range A-B", field="--only-seeds",
                            hint="e.g. --only-seeds 0-19 or --only-seeds 0-9,15") from None
        if a < 0 or b < a:
            raise UserError(f"--only-seeds: {part!r} is not a range of seeds >= 0 (A-B with A <= B)",
                            field="--only-seeds", hint="e.g. --only-seeds 20-39")
        seeds.update(range(a, b + 1))
    return seeds


def cmd_study(args) -> int:
    from subta.study import (
        StudySpec,
        load_results,
        plot_summary,
        run_study,
        study_markdown,
        summarise,
    )

    if args.only_seeds is not None and not args.summarise:
        raise UserError("--only-seeds filters the sessions of --summarise; give it with --summarise DIR",
                        field="--only-seeds", hint="to run other seeds, use --seeds N --first-seed K")
    if args.summarise:  # re-make the tables of an earlier study, run nothing
        results = [r for d in args.summarise for r in load_results(Path(d))]
        if args.only_seeds is not None:
            keep = _seed_set(args.only_seeds)
            results = [r for r in results if r.get("seed") in keep]
            if not results:
                raise UserError(f"no session of {' '.join(args.summarise)} has a seed in {args.only_seeds}",
                                field="--only-seeds", hint="the seeds are those of the studies' session folders")
        print(study_markdown(results))
        if args.plot:
            plot_summary(results, Path(args.plot))
            print(f"\nwrote {args.plot}")
        return 0

    def csv(v: str, what: str) -> tuple[str, ...]:
        items = tuple(x.strip() for x in v.split(",") if x.strip())
        if not items:
            raise UserError(f"--{what} needs a comma-separated list", field=f"--{what}")
        return items

    modes = csv(args.modes, "modes")
    bad = [m for m in modes if m not in ("m1", "m2", "m3")]
    if bad:
        raise UserError(f"unknown mode '{bad[0]}' (available: m1, m2, m3)", field="--modes")
    lib = _lib(args)
    tasks = csv(args.tasks, "tasks") if args.tasks else tuple(n for n in lib.names() if lib.get(n).n_blocks <= 5)
    for t in tasks:
        lib.path(t)
    if args.seeds < 1:
        raise UserError("--seeds must be at least 1", field="--seeds")
    seeds = tuple(range(args.first_seed, args.first_seed + args.seeds))
    spec = StudySpec(tasks, modes, seeds, args.config, tuple(args.set or []), Path(args.output),
                     tuple(args.tasks_dir or []))
    results = run_study(spec, jobs=args.jobs, resume=args.resume)
    rows = summarise(results)
    md = study_markdown(results)
    (Path(args.output) / "table.md").write_text(md + "\n")
    (Path(args.output) / "summary.json").write_text(json.dumps(rows, indent=2))
    if args.plot:
        plot_summary(results, Path(args.plot))
    print(md)
    print(f"\n{len(results)} sessions; per-session metrics in {args.output}/results.jsonl")
    return 0


# --- plumbing ---------------------------------------------------------------------------------


def _table(rows: list[tuple]) -> None:
    widths = [max(len(str(r[i])) for r in rows) for i in range(len(rows[0]))]
    for k, r in enumerate(rows):
        print("  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)).rstrip())
        if k == 0:
            print("  ".join("-" * w for w in widths))


def _add_plugin_parsers(sub) -> None:
    """CLI verbs that built-in plugins bring (dataset, intention, cameras); absent plugins add none."""
    import importlib

    for module in ("subta_learning.cli", "subta_vision.cli", "subta_twin.snapshot"):
        try:
            mod = importlib.import_module(module)
        except ImportError:
            continue
        mod.add_parsers(sub)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="subta", description="Supported bimanual teleoperation for structured assembly.")
    p.add_argument("--debug", action="store_true", help="show tracebacks for errors")
    p.add_argument("--tasks-dir", action="append", metavar="DIR", help="extra folder of task YAML files (repeatable)")
    sub = p.add_subparsers(dest="command", required=True)

    t = sub.add_parser("tasks", help="list, show, validate and render assembly tasks")
    ts = t.add_subparsers(dest="tasks_command", required=True)
    ts.add_parser("list", help="all tasks with their block counts and overlaps").set_defaults(fn=cmd_tasks_list)
    s = ts.add_parser("show", help="a task's goal graph as tables")
    s.add_argument("name")
    s.set_defaults(fn=cmd_tasks_show)
    s = ts.add_parser("validate", help="check task files; exit 2 if any is wrong")
    s.add_argument("files", nargs="+")
    s.set_defaults(fn=cmd_tasks_validate)
    s = ts.add_parser("render", help="draw a task's goal assembly to a PNG")
    s.add_argument("name")
    s.add_argument("-o", "--output", required=True, metavar="FILE.png")
    s.set_defaults(fn=cmd_tasks_render)

    pl = sub.add_parser("plugins", help="installed plugins")
    pls = pl.add_subparsers(dest="plugins_command", required=True)
    s = pls.add_parser("list", help="each plugin, its distribution, components and hooks")
    s.add_argument("-v", "--verbose", action="store_true", help="also list every component and its params")
    s.set_defaults(fn=cmd_plugins_list)

    c = sub.add_parser("config", help="inspect configs")
    cs = c.add_subparsers(dest="config_command", required=True)
    s = cs.add_parser("show", help="print the resolved config (extends and --set applied)")
    s.add_argument("file", nargs="?")
    s.add_argument("--set", action="append", metavar="KEY=VALUE")
    s.set_defaults(fn=cmd_config_show)
    s = cs.add_parser("schema", help="write JSON Schema for configs and tasks")
    s.add_argument("-o", "--output", default="schemas", metavar="DIR")
    s.set_defaults(fn=cmd_config_schema)

    s = cs.add_parser("reference", help="every config key and component param, as Markdown")
    s.add_argument("-o", "--output", metavar="FILE.md")
    s.set_defaults(fn=cmd_config_reference)

    r = sub.add_parser("run", help="run a session (default: configs/default.yaml)")
    r.add_argument("config", nargs="?", help="config YAML file")
    r.add_argument("--task")
    r.add_argument("--mode", choices=["m1", "m2", "m3"])
    r.add_argument("--seed", type=int)
    r.add_argument("--output", metavar="DIR")
    r.add_argument("--video", action="store_true", help="write session.mp4")
    r.add_argument("--realtime", action="store_true", help="pace the loop to the wall clock")
    r.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config key, e.g. seed=3")
    r.set_defaults(fn=cmd_run)

    from subta.cli.plan import add_parser as add_plan_parser

    add_plan_parser(sub)
    _add_plugin_parsers(sub)

    r = sub.add_parser("study", help="many sessions over tasks x modes x seeds, summarised like Table III")
    r.add_argument("config", nargs="?", help="base config (default: configs/<mode>.yaml)")
    r.add_argument("--tasks", help="comma-separated tasks (default: every task with at most 5 blocks)")
    r.add_argument("--modes", default="m1", help="comma-separated modes, e.g. m1,m2,m3")
    r.add_argument("--seeds", type=int, default=20, help="seeds per task and mode")
    r.add_argument("--first-seed", type=int, default=0)
    r.add_argument("--jobs", type=int, default=1, help="parallel processes")
    r.add_argument("--output", default="runs/study", metavar="DIR")
    r.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a config key in every session; one for support a mode does not run (behaviors "
                   "in m1, planner and intention in m1 and m2) is left out of that mode's sessions")
    r.add_argument("--resume", action="store_true",
                   help="finish an earlier run of the same study in --output: keep its finished sessions, run the rest")
    r.add_argument("--summarise", metavar="DIR", nargs="+",
                   help="print the tables of earlier studies from DIR/results.jsonl, one or more DIRs pooled "
                   "(runs nothing)")
    r.add_argument("--only-seeds", metavar="SEEDS", default=None,
                   help="with --summarise: only the sessions with these seeds, e.g. 0-19 or 0-9,15")
    r.add_argument("--plot", metavar="PNG", help="also draw success rate and precision per task and mode")
    r.set_defaults(fn=cmd_study)

    r = sub.add_parser("replay", help="re-run a recorded session from its operator stream")
    r.add_argument("dir", help="output folder of a session")
    r.add_argument("--output", metavar="DIR")
    r.add_argument("--video", action="store_true")
    r.set_defaults(fn=cmd_replay)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.fn(args) or 0)
    except UserError as exc:
        if args.debug:
            traceback.print_exc()
        print(exc.render(), file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
