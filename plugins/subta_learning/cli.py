"""CLI verbs of the learning plugin: ``dataset generate``, ``intention train``, ``intention evaluate``,
``intention score``.

``add_parsers(subparsers)`` adds them to the ``subta`` parser; each verb's function takes
the parsed args and returns an exit code. torch is imported only inside the train and
evaluate functions.
"""

from __future__ import annotations

import json
import shlex
import sys
from dataclasses import replace
from pathlib import Path

from subta.errors import UserError

__all__ = ["add_parsers", "cmd_dataset_generate", "cmd_intention_train", "cmd_intention_evaluate",
           "cmd_intention_score"]


def _command_line() -> str:
    return "subta " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:] else "(python API)"


def cmd_dataset_generate(args) -> int:
    from subta_learning.dataset import generate

    tasks = [t.strip() for t in args.tasks.split(",") if t.strip()] if args.tasks else None
    info = generate(args.subjects, args.episodes, args.output, tasks=tasks, seed=args.seed, config=args.config,
                    progress=not args.quiet, sets=args.set or [])
    print(f"{args.output}: {info['total_episodes']} episodes, {info['total_frames']} frames, "
          f"subjects {info['subjects']}")
    return 0


def _train_config(args):
    from subta_learning.train import PRESETS

    if args.preset not in PRESETS:
        raise UserError(f"unknown preset '{args.preset}' (available: {', '.join(PRESETS)})", field="--preset")
    cfg = PRESETS[args.preset]
    if args.epochs is not None:
        if args.epochs < 1:
            raise UserError("--epochs must be at least 1", field="--epochs")
        cfg = replace(cfg, epochs=args.epochs)
    if args.max_windows is not None:
        cfg = replace(cfg, max_train_windows=args.max_windows)
    return replace(cfg, seed=args.seed, threads=args.threads)


def cmd_intention_train(args) -> int:
    from subta_learning.dataset import Progress, read_info, windows
    from subta_learning.train import fit, predict, save_checkpoint, scores

    cfg = _train_config(args)
    info = read_info(args.data)
    w = windows(args.data, args.window, args.stride)
    bar = Progress(cfg.epochs, f"train {args.model}", enabled=not args.quiet)
    try:
        model, hist = fit(args.model, w, cfg, bar)
    finally:
        bar.close()
    train_scores = scores(w, predict(model, w))
    card = {"command": _command_line(), "task_names": w.task_names, "action_names": w.action_names,
            "window": {"length": args.window, "stride": args.stride, "fps": info["fps"]},
            "data": {"path": str(args.data), "episodes": info.get("total_episodes"),
                     "frames": info.get("total_frames"), "subjects": info.get("subjects"),
                     "windows": len(w), "generator": info.get("generator"),
                     "subta_version": info.get("subta_version")},
            "train": {"preset": args.preset, **{k: v for k, v in vars(cfg).items()}},
            "loss_history": hist,
            "scores": {"train_macro_f1": train_scores,
                       "note": "on the training data; see docs/intention.md for leave-one-subject-out scores"}}
    pt, cp = save_checkpoint(model, args.output, card)
    print(f"wrote {pt} and {cp}; loss {hist[0]:.3f} -> {hist[-1]:.3f}; train macro F1 "
          + ", ".join(f"{k} {v:.3f}" for k, v in train_scores.items()))
    return 0


def cmd_intention_evaluate(args) -> int:
    from subta_learning.dataset import windows
    from subta_learning.train import format_table, loso

    cfg = _train_config(args)
    archs = [a.strip() for a in args.models.split(",") if a.strip()]
    w = windows(args.data, args.window, args.stride)
    res = loso(w, archs, cfg, folds=args.folds, progress=not args.quiet, jobs=args.jobs,
               data=(args.data, args.window, args.stride))
    res["command"] = _command_line()
    res["data"] = {"path": str(args.data), "windows": len(w)}
    table = format_table(res)
    print(table)
    print(f"\n{res['n_folds']} folds, {len(w)} windows, {res['wall_s']} s "
          + ", ".join(f"{a} {m['train_s']} s" for a, m in res["models"].items()))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n", encoding="utf-8")
    return 0


def cmd_intention_score(args) -> int:
    """Macro F1, top-1 accuracy and per-action recall of a trained checkpoint on a dataset
    (e.g. one generated with another seed)."""
    from subta_learning.dataset import windows
    from subta_learning.train import load_checkpoint, predict, scores

    model, card = load_checkpoint(args.checkpoint)
    win = card.get("window") or {}
    length = int(args.window or win.get("length") or 60)
    stride = int(args.stride or win.get("stride") or 20)
    w = windows(args.data, length, stride)
    if not len(w):
        raise UserError(f"no window of {length} ticks in the dataset", file=str(args.data), field="--window")
    for key, have in (("task_names", w.task_names), ("action_names", w.action_names)):
        want = card.get(key)
        if want is not None and list(want) != list(have):
            raise UserError(f"the dataset's {key} differ from the checkpoint's ({', '.join(have)} against "
                            f"{', '.join(want)})", file=str(args.data), field=key)
    probs = predict(model, w)
    got = scores(w, probs)
    per_hand = {}
    for hand in ("left", "right"):
        truth, pred = getattr(w, hand), probs[hand].argmax(1)
        # recall of every action that occurs in the held-out truth (argmax prediction)
        recall = {a: float((pred[truth == i] == i).mean()) for i, a in enumerate(w.action_names) if (truth == i).any()}
        per_hand[hand] = {"top1": float((pred == truth).mean()), "recall": recall}
    res = {"command": _command_line(), "checkpoint": str(args.checkpoint), "data": str(args.data),
           "windows": len(w), "window": {"length": length, "stride": stride}, "macro_f1": got,
           "actions": per_hand, "trained_on": (card.get("data") or {}).get("path")}
    print(f"{args.checkpoint} on {args.data} ({len(w)} windows of {length} ticks, stride {stride}): macro F1 "
          + ", ".join(f"{k} {v:.3f}" for k, v in got.items()) + "; top-1 "
          + ", ".join(f"{h} {v['top1']:.3f}" for h, v in per_hand.items()))
    for hand, v in per_hand.items():
        print(f"  {hand} recall: " + ", ".join(f"{a} {r:.2f}" for a, r in v["recall"].items()))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n", encoding="utf-8")
    return 0


def _train_args(p) -> None:
    p.add_argument("--data", "--dataset", dest="data", required=True, metavar="DIR",
                   help="dataset folder from `subta dataset generate`")
    p.add_argument("--preset", default="full", help="training preset: full (default) or ci (tiny, seconds)")
    p.add_argument("--epochs", type=int, help="override the preset's epochs")
    p.add_argument("--max-windows", type=int, help="train on a random subset of this many windows")
    p.add_argument("--window", type=int, default=60, help="window length in ticks (default 60 = 3 s)")
    p.add_argument("--stride", type=int, default=20, help="window stride in ticks (default 20 = 1 s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")


def add_parsers(subparsers) -> None:
    """Add ``dataset`` and ``intention`` verbs to the ``subta`` sub-command parser."""
    d = subparsers.add_parser("dataset", help="make training data for the intention estimator")
    ds = d.add_subparsers(dest="dataset_command", required=True)
    g = ds.add_parser("generate", help="run simulated sessions and write them as an episode dataset")
    g.add_argument("--subjects", type=int, default=12, help="number of simulated subjects (default 12)")
    g.add_argument("--episodes", "--episodes-per-subject", dest="episodes", type=int, default=16,
                   help="episodes per subject (default 16)")
    g.add_argument("--tasks", help="comma-separated tasks (default: the study tasks, cycled)")
    g.add_argument("--seed", type=int, default=0, help="seed of the episode seeds (block layouts)")
    g.add_argument("--config", help="session config file (default configs/default.yaml)")
    g.add_argument("--set", action="append", metavar="KEY=VALUE", help="config override for every session")
    g.add_argument("-o", "--output", required=True, metavar="DIR")
    g.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    g.set_defaults(fn=cmd_dataset_generate)

    i = subparsers.add_parser("intention", help="train and evaluate task and intention estimators")
    its = i.add_subparsers(dest="intention_command", required=True)
    t = its.add_parser("train", help="train one model on a whole dataset and save a checkpoint")
    _train_args(t)
    t.add_argument("--model", default="gnn", help="gnn (default), cnn, har or hier")
    t.add_argument("-o", "--output", required=True, metavar="FILE.pt", help="weights; the model card is FILE.json")
    t.set_defaults(fn=cmd_intention_train)
    e = its.add_parser("evaluate", help="leave-one-subject-out macro F1 of every model (paper Table IV)")
    _train_args(e)
    e.add_argument("--models", default="cnn,hier,har,gnn", help="comma-separated models")
    e.add_argument("--protocol", default="loso", choices=["loso"],
                   help="cross-validation protocol: loso = leave one subject out (the paper's)")
    e.add_argument("--folds", type=int, default=0, help="only the first N subjects as folds (0: all)")
    e.add_argument("--jobs", type=int, default=1, help="(fold, model) runs trained at once, one process each")
    e.add_argument("--json", metavar="FILE", help="also write all fold results as JSON")
    e.set_defaults(fn=cmd_intention_evaluate)
    sc = its.add_parser("score", help="macro F1, top-1 accuracy and per-action recall of a trained "
                         "checkpoint on a dataset (held-out data)")
    sc.add_argument("--checkpoint", required=True, metavar="FILE.pt", help="weights with their FILE.json card")
    sc.add_argument("--data", "--dataset", dest="data", required=True, metavar="DIR",
                    help="dataset folder from `subta dataset generate`")
    sc.add_argument("--window", type=int, help="window length in ticks (default: the checkpoint's)")
    sc.add_argument("--stride", type=int, help="window stride in ticks (default: the checkpoint's)")
    sc.add_argument("--json", metavar="FILE", help="also write the scores as JSON")
    sc.set_defaults(fn=cmd_intention_score)
