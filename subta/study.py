"""User-study style batches: many sessions over tasks x modes x seeds, and a Table III.

``subta study --tasks arch,horse --modes m1,m2 --seeds 20`` runs every combination
(in parallel processes with ``--jobs``), keeps each session's output folder, and
summarises them like the paper's Table III: time, success rate, progress, orientation
and position error, mean and std, per task and overall.
"""

from __future__ import annotations

import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

__all__ = ["StudySpec", "run_study", "summarise", "table_markdown", "study_markdown"]


@dataclass(frozen=True)
class StudySpec:
    tasks: tuple[str, ...]
    modes: tuple[str, ...]
    seeds: tuple[int, ...]
    config: str | None
    sets: tuple[str, ...]
    output: Path
    tasks_dirs: tuple[str, ...] = ()


_SUPPORT = ("intention", "planner", "behaviors")  # the components a mode may run without


def _unused_sets(sets: tuple[str, ...], mode: str) -> tuple[str, ...]:
    """The ``--set`` expressions for a support component that ``mode`` does not run (M1 runs no
    behaviors, M2 no planner or intention): a study leaves them out of that mode's sessions, so
    ``--modes m1,m2,m3 --set behaviors.X=...`` compares the three modes with M1 as it is."""
    from subta.config.loader import MODE_USES

    uses = MODE_USES.get(mode)
    if uses is None:
        return ()
    return tuple(e for e in sets if "=" in e and _section(e) in _SUPPORT and _section(e) not in uses)


def _section(expr: str) -> str:
    """The config section a ``--set KEY=VALUE`` expression writes to."""
    return expr.partition("=")[0].strip().partition(".")[0]


def _resolve(config: str | None, sets: tuple[str, ...], task: str, mode: str, seed: int, out: Path,
             tasks_dirs: tuple[str, ...]):
    """The resolved config of one session of a study (as ``subta run`` would resolve it, without
    the ``--set`` expressions for support the mode does not run: ``_unused_sets``)."""
    from subta.config.loader import load_config

    mode_cfg = Path(__file__).resolve().parents[1] / "configs" / f"{mode}.yaml"
    base = config or (str(mode_cfg) if mode_cfg.exists() else None)
    overrides = {"task": task, "mode": mode, "seed": seed, "output": str(out)}
    if tasks_dirs:
        overrides["tasks_dirs"] = list(tasks_dirs)
    skip = _unused_sets(sets, mode)
    return load_config(base, [e for e in sets if e not in skip], overrides)


def _one(args: tuple) -> dict:
    from subta.plugins.manager import get_manager
    from subta.session.runner import run_session

    rc = _resolve(*args)
    t0 = time.perf_counter()
    res = run_session(rc, get_manager())
    m = dict(res.metrics)
    m["wall_s"] = time.perf_counter() - t0
    m["output"] = str(res.output_dir)
    return m


def _first_difference(a, b, path: str = "") -> str | None:
    """The first key path where two JSON values differ (None if equal)."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                return f"{path}{k}"
            d = _first_difference(a[k], b[k], f"{path}{k}.")
            if d is not None:
                return d
        return None
    return None if a == b else path.rstrip(".") or "(whole config)"


def _finished(args: tuple, earlier: dict[str, dict]) -> dict | None:
    """A session of the study that an earlier run of it finished: its result line (from
    ``earlier``, keyed by output folder, else rebuilt from its ``metrics.json``), or None
    when it has to run (no metrics, or interrupted). A finished session recorded under
    another config raises UserError naming the folder and the first field that differs."""
    from subta.errors import UserError

    out = Path(args[5])
    mfile = out / "metrics.json"
    if not mfile.is_file():
        return None
    try:
        metrics = json.loads(mfile.read_text(encoding="utf-8"))
        saved = json.loads((out / "config.json").read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None  # a session cut off while writing: run it again
    if not isinstance(metrics, dict) or metrics.get("end_reason") in (None, "interrupted"):
        return None
    now = _resolve(*args).config.model_dump(mode="json")
    diff = _first_difference(saved, now)
    if diff is not None:
        raise UserError("this session was recorded with another config than the study's", file=str(out / "config.json"),
                        field=diff,
                        hint="resume with the same CONFIG and --set options, or give the study another --output")
    line = earlier.get(str(out))
    if line is None:
        line = {k: v for k, v in metrics.items() if k != "per_block"}
        line["output"] = str(out)
    return line


def _earlier_lines(path: Path) -> tuple[list[dict], int]:
    """The readable result lines of an earlier run's ``results.jsonl`` and how many lines were
    not (a process killed while writing leaves a cut-off last line)."""
    good, bad = [], 0
    if not path.is_file():
        return good, bad
    for line in path.read_text(encoding="utf-8").splitlines():
        if not line.strip():
            continue
        try:
            r = json.loads(line)
        except json.JSONDecodeError:
            bad += 1
            continue
        if isinstance(r, dict) and r.get("output"):
            good.append(r)
        else:
            bad += 1
    return good, bad


def run_study(spec: StudySpec, jobs: int = 1, progress: bool = True, resume: bool = False) -> list[dict]:
    """Run every (task, mode, seed); results are also appended to ``results.jsonl`` as they finish.

    An output folder that already holds a study's ``results.jsonl`` is not overwritten:
    without ``resume`` that is a UserError. With ``resume`` the sessions an earlier run
    finished (``metrics.json`` written, not interrupted, the same resolved config) are kept
    and only the others run; lines of the earlier ``results.jsonl`` for sessions outside
    this study are kept too. The earlier file is first copied to ``results.jsonl.bak``.
    """
    from subta.errors import UserError

    spec.output.mkdir(parents=True, exist_ok=True)
    if progress:
        for m in spec.modes:
            skip = _unused_sets(spec.sets, m)
            if skip:
                sys.stderr.write(f"  {m} runs without {', '.join(sorted({_section(e) for e in skip}))}: "
                                 f"{' '.join('--set ' + e for e in skip)} left out of its sessions\n")
    todo = [(spec.config, spec.sets, t, m, s, spec.output / f"{t}-{m}-seed{s}", spec.tasks_dirs)
            for m in spec.modes for t in spec.tasks for s in spec.seeds]
    path = spec.output / "results.jsonl"
    earlier, n_bad = _earlier_lines(path)
    if not resume and (earlier or n_bad):
        raise UserError(f"{spec.output} already holds a study ({len(earlier)} sessions in results.jsonl)",
                        file=str(path), field="--output",
                        hint="add --resume to finish it (finished sessions are kept), or give another --output")
    results: list[dict] = []
    kept: list[dict] = []
    if resume:
        by_out = {r["output"]: r for r in earlier}
        left = []
        for args in todo:
            line = _finished(args, by_out)
            if line is None:
                left.append(args)
            else:
                kept.append(line)
        ours = {str(a[5]) for a in todo}
        kept += [r for r in earlier if r["output"] not in ours]
        if path.is_file():
            (spec.output / "results.jsonl.bak").write_bytes(path.read_bytes())
        if progress:
            sys.stderr.write(f"  resuming {spec.output}: {len(todo) - len(left)} of {len(todo)} sessions finished "
                             f"already, {len(left)} to run" + (f" ({n_bad} unreadable line(s) dropped)" if n_bad else "")
                             + "\n")
        todo = left
    log = path.open("w", encoding="utf-8")
    for r in kept:
        log.write(json.dumps({k: v for k, v in r.items() if k != "per_block"}) + "\n")
    log.flush()
    t0 = time.perf_counter()

    def report(m: dict) -> None:
        results.append(m)
        log.write(json.dumps({k: v for k, v in m.items() if k != "per_block"}) + "\n")
        log.flush()
        if progress:
            n, total = len(results), len(todo)
            eta = (time.perf_counter() - t0) / n * (total - n)
            sys.stderr.write(f"\r  [{'#' * (25 * n // total)}{'.' * (25 - 25 * n // total)}] {n}/{total} sessions, "
                             f"eta {eta / 60:.1f} min  ")
            sys.stderr.flush()

    try:
        if jobs <= 1:
            for args in todo:
                report(_one(args))
        else:
            with ProcessPoolExecutor(max_workers=jobs) as pool:
                futures = [pool.submit(_one, a) for a in todo]
                for f in as_completed(futures):
                    report(f.result())
    finally:
        log.close()
        if progress and todo:
            sys.stderr.write("\n")
    if kept:
        return load_results(spec.output)  # with each kept session's per-block metrics read back
    return results


def _mean_std(xs: list[float]) -> tuple[float | None, float | None]:
    xs = [x for x in xs if x is not None and not (isinstance(x, float) and math.isnan(x))]
    if not xs:
        return None, None
    m = sum(xs) / len(xs)
    sd = math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1)) if len(xs) > 1 else 0.0
    return m, sd


# The tasks of the paper's Table III; its "Overall" row is over these four.
PAPER_TASKS = ("tuningfork-ly", "arch", "snake", "frame")
PAPER_OVERALL = "Overall (paper's 4 tasks)"


def _groups(results: list[dict]):
    """(task, mode, sessions) per task and mode, then an "Overall" group per mode over all
    tasks, and one over the paper's four Table III tasks (comparable with its Overall)
    when the study has other tasks too."""
    modes = sorted({r["mode"] for r in results})
    tasks = sorted({r["task"] for r in results})
    groups = [*tasks, "Overall"]
    if set(tasks) & set(PAPER_TASKS) and set(tasks) - set(PAPER_TASKS):
        groups.append(PAPER_OVERALL)
    for task in groups:
        for mode in modes:
            rs = [r for r in results if r["mode"] == mode and (
                task == "Overall" or r["task"] == task or (task == PAPER_OVERALL and r["task"] in PAPER_TASKS))]
            if rs:
                yield task, mode, rs


def summarise(results: list[dict]) -> list[dict]:
    """One row per (task, mode) plus an Overall row per mode.

    Time is the mean over successful sessions (as a completion time); errors are means
    over sessions that placed at least two blocks (the anchor has no error).
    """
    rows = []
    for task, mode, rs in _groups(results):
        ok = [r for r in rs if r["success"]]
        t = _mean_std([r["time_s"] for r in ok])
        prog = _mean_std([r["progress"] for r in rs])
        ori = _mean_std([r["ori_err_deg"] for r in rs])
        pos = _mean_std([r["pos_err_m"] for r in rs])
        rows.append({"task": task, "mode": mode, "n": len(rs), "success_rate": len(ok) / len(rs),
                     "time_s": t, "progress": prog, "ori_err_deg": ori, "pos_err_m": pos,
                     "knocked_per_session": sum(len(r.get("knocked") or []) for r in rs) / len(rs),
                     "lost_per_session": sum(len(r.get("lost_blocks") or []) for r in rs) / len(rs)})
    return rows


def _fmt(ms: tuple, spec: str, scale: float = 1.0, pct: bool = False) -> str:
    m, s = ms
    if m is None:
        return "-"
    if pct:
        return f"{m * 100:.1f}% ± {s * 100:.1f}%"
    return f"{m * scale:{spec}} ± {s * scale:{spec}}"


def table_markdown(rows: list[dict]) -> str:
    out = ["| Task | Mode | n | Time (s) | Success rate | Progress | Orientation error (deg) | Position error (m) "
           "| Knocked blocks / session | Blocks off the table / session |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['task']} | {r['mode'].upper()} | {r['n']} | {_fmt(r['time_s'], '.2f')} | "
                   f"{r['success_rate'] * 100:.1f}% | {_fmt(r['progress'], '', pct=True)} | "
                   f"{_fmt(r['ori_err_deg'], '.3f')} | {_fmt(r['pos_err_m'], '.3f')} | {r['knocked_per_session']:.2f} | "
                   f"{r.get('lost_per_session', 0.0):.2f} |")
    return "\n".join(out)


def load_results(output: Path) -> list[dict]:
    """The sessions of an earlier study (``DIR/results.jsonl``), with each session's
    per-block metrics read back from its ``metrics.json`` where it still exists."""
    from subta.errors import UserError

    path = Path(output) / "results.jsonl"
    if not path.is_file():
        raise UserError(f"no study results at {path}", file=str(path), hint="run `subta study --output DIR` first")
    results = []
    for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if not line.strip():
            continue
        try:
            r = json.loads(line)
            for key in ("task", "mode", "success", "progress"):
                r[key]  # noqa: B018 - presence check
        except (json.JSONDecodeError, KeyError, TypeError) as e:
            raise UserError(f"not a session result ({e})", file=str(path), line=i,
                            hint="each line must be one session's metrics as written by `subta study`") from None
        m = Path(r.get("output") or "") / "metrics.json"
        if "per_block" not in r and m.is_file():
            try:
                r["per_block"] = json.loads(m.read_text(encoding="utf-8")).get("per_block") or []
            except json.JSONDecodeError:
                r["per_block"] = []
        results.append(r)
    return results


def precision_rows(results: list[dict]) -> list[dict]:
    """Placement precision: errors over the correctly placed blocks only (not the anchor),
    so the support's precision shows apart from failed placements."""
    rows = []
    for task, mode, rs in _groups(results):
        blocks = [b for r in rs for b in (r.get("per_block") or []) if b.get("correct") and not b.get("anchor")]
        rows.append({"task": task, "mode": mode, "n_sessions": len(rs), "n_blocks": len(blocks),
                     "pos_err_m": _mean_std([b["pos_err_m"] for b in blocks]),
                     "ori_err_deg": _mean_std([b["ori_err_deg"] for b in blocks])})
    return rows


def precision_markdown(rows: list[dict]) -> str:
    out = ["| Task | Mode | sessions | correct blocks | Position error (m) | Orientation error (deg) |",
           "|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['task']} | {r['mode'].upper()} | {r['n_sessions']} | {r['n_blocks']} | "
                   f"{_fmt(r['pos_err_m'], '.4f')} | {_fmt(r['ori_err_deg'], '.2f')} |")
    return "\n".join(out)


# The paper's Table III, Overall row (over PAPER_TASKS): facts to compare a study with.
# Time and the errors are "mean ± sd" over the paper's trials; where a task had one
# successful trial (tuningfork-ly M1 and M2, success 1/9 and 1/8) its time *and* errors
# have no sd ("± --"), so both are over successful trials only.
PAPER_TABLE3_OVERALL = {
    "m1": {"time_s": 83.71, "success_rate": 0.556, "progress": 0.736, "ori_err_deg": 4.947, "pos_err_m": 0.033},
    "m2": {"time_s": 78.45, "success_rate": 0.697, "progress": 0.831, "ori_err_deg": 2.399, "pos_err_m": 0.021},
    "m3": {"time_s": 79.18, "success_rate": 0.750, "progress": 0.854, "ori_err_deg": 1.927, "pos_err_m": 0.016},
}
PAPER_BAND = 0.30  # "within 30 % of the paper's figures" (the calibration target of the M1 operator)


def paper_rows(results: list[dict]) -> list[dict]:
    """Per mode, the study's paper's-four-task means beside Table III's Overall: errors over
    all sessions and over the successful sessions only (the paper's), each with whether it
    lies within ``PAPER_BAND`` of the paper's figure (the "Overall" rows of ``summarise``
    over those tasks)."""
    sub = [r for r in results if r["task"] in PAPER_TASKS]
    every = {r["mode"]: r for r in summarise(sub) if r["task"] == "Overall"}
    ok = {r["mode"]: r for r in summarise([r for r in sub if r["success"]]) if r["task"] == "Overall"}
    rows = []
    for mode, a in every.items():
        paper = PAPER_TABLE3_OVERALL.get(mode)
        if paper is None:
            continue
        o = ok.get(mode)
        for key in ("time_s", "success_rate", "progress", "ori_err_deg", "pos_err_m"):
            if key == "success_rate":
                all_v, ok_v = a[key], None
            elif key == "progress":
                all_v, ok_v = a[key][0], None
            elif key == "time_s":  # summarise's time is already over the successful sessions
                all_v, ok_v = None, a[key][0]
            else:
                all_v, ok_v = a[key][0], (o[key][0] if o else None)

            def within(v: float | None, ref: float = paper[key]) -> bool | None:
                return None if v is None else abs(v - ref) <= PAPER_BAND * ref

            rows.append({"mode": mode, "measure": key, "paper": paper[key], "n": a["n"], "n_ok": o["n"] if o else 0,
                         "all": all_v, "all_within": within(all_v), "ok": ok_v, "ok_within": within(ok_v),
                         "all_se": _std_error(sub, mode, key, False) if all_v is not None else None,
                         "ok_se": _std_error(sub, mode, key, True) if ok_v is not None else None})
    return rows


def _std_error(results: list[dict], mode: str, key: str, successful: bool) -> float | None:
    """Standard error of a study mean (sd / sqrt(n) over the sessions that have the value,
    a success counting 1 and a failure 0), so a reader sees how far a "within 30 %" can be
    trusted: the same code with other seeds gives a mean about this far off."""
    rs = [r for r in results if r["mode"] == mode and (r["success"] or not successful)]
    if key == "success_rate":
        vals = [1.0 if r["success"] else 0.0 for r in rs]
    else:
        vals = [float(r[key]) for r in rs if r.get(key) is not None and not math.isnan(float(r[key]))]
    if len(vals) < 2:
        return None
    return _mean_std(vals)[1] / math.sqrt(len(vals))


def paper_markdown(rows: list[dict]) -> str:
    fmt = {"time_s": ".1f", "ori_err_deg": ".2f", "pos_err_m": ".4f"}
    names = {"time_s": "time (s)", "success_rate": "success rate", "progress": "progress",
             "ori_err_deg": "orientation error (deg)", "pos_err_m": "position error (m)"}

    def num(v, key):
        return f"{v * 100:.1f}%" if key in ("success_rate", "progress") else f"{v:{fmt[key]}}"

    def cell(v, key, w, se=None):
        if v is None:
            return "-"
        txt = num(v, key) + ("" if se is None else f" (SE {num(se, key)})")
        return txt + ("" if w is None else (" (within 30 %)" if w else " (outside 30 %)"))

    out = ["| Mode | Measure | Paper (Table III Overall) | All sessions | Successful sessions only |",
           "|---|---|---|---|---|"]
    for r in rows:
        k = r["measure"]
        out.append(f"| {r['mode'].upper()} | {names[k]} | {cell(r['paper'], k, None)} | "
                   f"{cell(r['all'], k, r['all_within'], r.get('all_se'))} | "
                   f"{cell(r['ok'], k, r['ok_within'], r.get('ok_se'))} |")
    out.append("")
    out.append("SE: the standard error of the study's mean (sd / sqrt(n) over the sessions; the success rate "
               "as the mean of 1s and 0s). A figure within the 30 % band by less than about two SE could fall "
               "outside it with other seeds.")
    return "\n".join(out)


def plot_summary(results: list[dict], path: Path) -> None:
    """A picture of a study: per task and mode, success rate, and the position and
    orientation errors over correctly placed blocks (mean, with the std as error bar)."""
    from subta.errors import UserError

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise UserError("plotting needs matplotlib", hint="pip install 'subta[visualization]'") from None
    rows = summarise(results)
    prec = {(r["task"], r["mode"]): r for r in precision_rows(results)}
    modes = sorted({r["mode"] for r in rows})
    tasks = list(dict.fromkeys(r["task"] for r in rows))
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    w = 0.8 / max(1, len(modes))
    for k, mode in enumerate(modes):
        xs = [i + (k - (len(modes) - 1) / 2) * w for i in range(len(tasks))]
        by = {r["task"]: r for r in rows if r["mode"] == mode}
        axes[0].bar(xs, [100 * by[t]["success_rate"] if t in by else 0 for t in tasks], w, label=mode.upper())
        for ax, key, scale in ((axes[1], "pos_err_m", 1000.0), (axes[2], "ori_err_deg", 1.0)):
            ms = [prec.get((t, mode), {}).get(key, (None, None)) for t in tasks]
            ax.bar(xs, [m * scale if m is not None else math.nan for m, _s in ms], w,  # nan: no correct block
                   yerr=[s * scale if s is not None else math.nan for _m, s in ms], capsize=2, label=mode.upper())
    for ax, title in zip(axes, ("success rate (%)", "position error, correct blocks (mm)",
                                "orientation error, correct blocks (deg)"), strict=True):
        ax.set_xticks(range(len(tasks)))
        ax.set_xticklabels(tasks, rotation=40, ha="right", fontsize=8)
        ax.set_title(title, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8)
    n = len(results)
    fig.suptitle(f"{n} sessions", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def study_markdown(results: list[dict]) -> str:
    """The tables of a study: all sessions (Table III style), correctly placed blocks only,
    successful sessions only (the errors of the placements a session finished with, apart
    from sessions that failed), and, where it has the paper's tasks, the paper's figures
    beside its own."""
    ok = [r for r in results if r["success"]]
    out = table_markdown(summarise(results)) + "\n\nCorrectly placed blocks only:\n\n" + \
        precision_markdown(precision_rows(results))
    out += "\n\nSuccessful sessions only:\n\n" + (table_markdown(summarise(ok)) if ok else "(none)")
    prows = paper_rows(results)
    if prows:
        out += ("\n\nAgainst the paper (its four Table III tasks; its time and errors are over successful "
                "trials):\n\n" + paper_markdown(prows))
    return out
