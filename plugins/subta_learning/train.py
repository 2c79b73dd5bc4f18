"""Training, losses, metrics, leave-one-subject-out evaluation and checkpoints (torch)."""

from __future__ import annotations

import datetime as _dt
import json
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from subta.errors import UserError
from subta_learning.dataset import Progress, Windows
from subta_learning.models import MODEL_TITLES, MODELS, IntentionModel, build_model

__all__ = ["TrainConfig", "PRESETS", "pos_weight", "class_alpha", "focal_loss", "IntentionLoss", "fit",
           "predict", "macro_f1", "multilabel_macro_f1", "scores", "loso", "format_table", "save_checkpoint",
           "load_checkpoint", "to_tensors"]


@dataclass
class TrainConfig:
    epochs: int = 12
    batch_size: int = 64
    lr: float = 1e-3
    gamma: float = 2.0               # focal-loss focusing parameter of the action heads
    alpha: str = "balanced"          # per-class focal alpha: "balanced" (inverse frequency) or "none" (all 1)
    seed: int = 0
    threads: int = 1
    max_train_windows: int = 0       # 0: all; else a random subset per fit (for quick runs)
    model_kwargs: dict = field(default_factory=dict)


PRESETS: dict[str, TrainConfig] = {
    # 12 folds x 4 models with `--jobs 2` on two CPU cores in under an hour for the default
    # dataset (12 subjects x 16 episodes, ~11k windows): see docs/intention.md for the timing.
    "full": TrainConfig(epochs=10, max_train_windows=6000),
    # Seconds: for CI and tests on a tiny dataset.
    "ci": TrainConfig(epochs=4, batch_size=32),
}


# --- losses ----------------------------------------------------------------------------------


def pos_weight(task: np.ndarray | torch.Tensor) -> torch.Tensor:
    """Per-class ``negatives / positives`` for BCE; a class with no positives gets 1."""
    t = torch.as_tensor(np.asarray(task), dtype=torch.float32)
    pos = t.sum(0)
    neg = t.shape[0] - pos
    return torch.where(pos > 0, neg / pos.clamp_min(1.0), torch.ones_like(pos))


def class_alpha(labels: np.ndarray, n_classes: int) -> torch.Tensor:
    """Inverse-frequency class weights, mean 1 over the classes present; absent classes get 1."""
    counts = np.bincount(np.asarray(labels, dtype=np.int64), minlength=n_classes).astype(np.float64)
    present = counts > 0
    w = np.ones(n_classes)
    w[present] = counts[present].sum() / (present.sum() * counts[present])
    return torch.tensor(w, dtype=torch.float32)


def focal_loss(logits: torch.Tensor, target: torch.Tensor, gamma: float = 2.0,
               alpha: torch.Tensor | float | None = None) -> torch.Tensor:
    """Focal loss (Lin et al. 2017): ``-alpha_t (1 - p_t)^gamma log p_t``, mean over the batch.

    ``p_t`` is the softmax probability of the true class (not a weighted cross-entropy's
    exp(-loss)), and ``alpha`` (scalar or per-class vector) multiplies separately.
    """
    logp = torch.log_softmax(logits, dim=-1)
    logpt = logp.gather(1, target[:, None]).squeeze(1)
    pt = logpt.exp()
    loss = -((1.0 - pt) ** gamma) * logpt
    if alpha is not None:
        a = alpha[target] if isinstance(alpha, torch.Tensor) and alpha.ndim > 0 else alpha
        loss = a * loss
    return loss.mean()


class IntentionLoss(nn.Module):
    """Class-weighted BCE for the task head plus focal loss for each action head."""

    def __init__(self, task_pos_weight: torch.Tensor, alpha_left: torch.Tensor | None,
                 alpha_right: torch.Tensor | None, gamma: float = 2.0):
        super().__init__()
        self.bce = nn.BCEWithLogitsLoss(pos_weight=task_pos_weight)
        self.alpha_left, self.alpha_right, self.gamma = alpha_left, alpha_right, gamma

    def forward(self, out: dict, task: torch.Tensor, left: torch.Tensor, right: torch.Tensor) -> dict:
        lt = self.bce(out["task"], task)
        ll = focal_loss(out["left"], left, self.gamma, self.alpha_left)
        lr = focal_loss(out["right"], right, self.gamma, self.alpha_right)
        return {"loss": lt + ll + lr, "task": lt, "left": ll, "right": lr}


# --- training --------------------------------------------------------------------------------


def to_tensors(w: Windows) -> dict[str, torch.Tensor]:
    return {"hands": torch.from_numpy(w.hands), "blocks": torch.from_numpy(w.blocks),
            "mask": torch.from_numpy(w.block_mask), "task": torch.from_numpy(w.task),
            "left": torch.from_numpy(w.left), "right": torch.from_numpy(w.right)}


def fit(arch: str, train: Windows, cfg: TrainConfig, progress: Progress | None = None,
        log: list | None = None) -> tuple[IntentionModel, list[float]]:
    """Train a fresh model; returns it (in eval mode) and the mean training loss per epoch."""
    torch.set_num_threads(max(1, cfg.threads))
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    if cfg.max_train_windows and len(train) > cfg.max_train_windows:
        train = train.subset(np.sort(rng.choice(len(train), cfg.max_train_windows, replace=False)))
    model = build_model(arch, n_tasks=len(train.task_names), n_actions=len(train.action_names),
                        max_blocks=train.blocks.shape[2], window=train.hands.shape[1], **cfg.model_kwargs)
    d = to_tensors(train)
    model.set_normalization(d["hands"], d["blocks"], d["mask"])
    none = cfg.alpha == "none"
    crit = IntentionLoss(pos_weight(train.task),
                         None if none else class_alpha(train.left, model.n_actions),
                         None if none else class_alpha(train.right, model.n_actions), cfg.gamma)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    n = len(train)
    history = []
    for _epoch in range(cfg.epochs):
        model.train()
        perm = torch.from_numpy(rng.permutation(n))
        total, count = 0.0, 0
        for s in range(0, n, cfg.batch_size):
            idx = perm[s:s + cfg.batch_size]
            out = model(d["hands"][idx], d["blocks"][idx], d["mask"][idx])
            loss = crit(out, d["task"][idx], d["left"][idx], d["right"][idx])["loss"]
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += loss.detach().item() * len(idx)
            count += len(idx)
        history.append(total / max(1, count))
        if progress is not None:
            progress.update(1, f"{arch} loss {history[-1]:.3f}")
        if log is not None:
            log.append({"arch": arch, "epoch": len(history), "loss": history[-1]})
    model.eval()
    return model, history


@torch.inference_mode()
def predict(model: IntentionModel, w: Windows, batch_size: int = 256) -> dict[str, np.ndarray]:
    """Task probabilities (sigmoid) and action probabilities (softmax)."""
    model.eval()
    d = to_tensors(w)
    outs: dict[str, list] = {"task": [], "left": [], "right": []}
    for s in range(0, len(w), batch_size):
        sl = slice(s, s + batch_size)
        o = model(d["hands"][sl], d["blocks"][sl], d["mask"][sl])
        outs["task"].append(torch.sigmoid(o["task"]).numpy())
        outs["left"].append(torch.softmax(o["left"], -1).numpy())
        outs["right"].append(torch.softmax(o["right"], -1).numpy())
    return {k: np.concatenate(v) for k, v in outs.items()}


# --- metrics ---------------------------------------------------------------------------------


def _f1(tp: float, fp: float, fn: float) -> float:
    d = 2 * tp + fp + fn
    return 2 * tp / d if d else 0.0


def macro_f1(y_true: np.ndarray, y_pred: np.ndarray, n_classes: int) -> float:
    """Macro F1 over the classes that occur in the truth or the predictions."""
    y_true, y_pred = np.asarray(y_true), np.asarray(y_pred)
    vals = []
    for c in range(n_classes):
        t, p = y_true == c, y_pred == c
        if not (t.any() or p.any()):
            continue
        vals.append(_f1(float((t & p).sum()), float((~t & p).sum()), float((t & ~p).sum())))
    return float(np.mean(vals)) if vals else 0.0


def multilabel_macro_f1(y_true: np.ndarray, y_prob: np.ndarray, threshold: float = 0.5) -> float:
    """Macro F1 over task labels (threshold 0.5), over labels present in truth or predictions."""
    t = np.asarray(y_true) > 0.5
    p = np.asarray(y_prob) >= threshold
    vals = []
    for c in range(t.shape[1]):
        if not (t[:, c].any() or p[:, c].any()):
            continue
        tc, pc = t[:, c], p[:, c]
        vals.append(_f1(float((tc & pc).sum()), float((~tc & pc).sum()), float((tc & ~pc).sum())))
    return float(np.mean(vals)) if vals else 0.0


def scores(w: Windows, probs: dict[str, np.ndarray]) -> dict[str, float]:
    n = len(w.action_names)
    return {"left": macro_f1(w.left, probs["left"].argmax(1), n),
            "right": macro_f1(w.right, probs["right"].argmax(1), n),
            "task": multilabel_macro_f1(w.task, probs["task"])}


# --- leave-one-subject-out -------------------------------------------------------------------


_WORKER_CACHE: dict = {}


def _fold_job(job: dict) -> dict:
    """One (held-out subject, model) training run; in a worker process the windows are
    loaded once from the dataset folder and cached."""
    w = job.get("windows")
    if w is None:
        from subta_learning.dataset import windows

        key = (job["data"], job["length"], job["stride"])
        if key not in _WORKER_CACHE:
            _WORKER_CACHE.clear()
            _WORKER_CACHE[key] = windows(*key)
        w = _WORKER_CACHE[key]
    s, arch, cfg = job["subject"], job["arch"], job["cfg"]
    t0 = time.perf_counter()
    test = w.subset(np.flatnonzero(w.subject == s))
    model, hist = fit(arch, w.subset(np.flatnonzero(w.subject != s)), cfg, job.get("progress"))
    sc = scores(test, predict(model, test))
    return {"subject": s, "arch": arch, **sc, "loss_first": hist[0], "loss_last": hist[-1],
            "n_test": len(test), "train_s": time.perf_counter() - t0}


def loso(w: Windows, archs: list[str], cfg: TrainConfig, folds: int = 0, progress: bool = True,
         jobs: int = 1, data: tuple | None = None) -> dict:
    """Leave-one-subject-out CV: per model and fold, macro F1 of the three heads on the held-out subject.

    ``jobs > 1`` trains that many (fold, model) runs at once in worker processes, one
    torch thread each; it needs ``data=(dataset_dir, length, stride)`` so that workers
    load the windows themselves instead of receiving them pickled.
    """
    subjects = sorted(int(s) for s in np.unique(w.subject))
    if len(subjects) < 2:
        raise UserError("leave-one-subject-out needs at least two subjects in the dataset", field="subjects")
    if folds:
        subjects = subjects[:folds]
    for a in archs:
        if a not in MODELS:
            raise UserError(f"unknown model '{a}' (available: {', '.join(MODELS)})", field="models")
    t0 = time.perf_counter()
    runs: list[dict] = []
    specs = [(s, a) for s in subjects for a in archs]
    if jobs <= 1 or data is None:
        bar = Progress(len(specs) * cfg.epochs, "loso epochs", enabled=progress)
        try:
            for s, a in specs:
                runs.append(_fold_job({"windows": w, "subject": s, "arch": a, "cfg": cfg, "progress": bar}))
        finally:
            bar.close()
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        bar = Progress(len(specs), "loso runs", enabled=progress)
        # Slow models first, so the pool does not end waiting on one long run.
        order = {"gnn": 0, "har": 1, "hier": 2, "cnn": 3}
        specs.sort(key=lambda sa: (order.get(sa[1], 9), sa[0]))
        cfg1 = replace(cfg, threads=1)
        try:
            with ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn")) as pool:
                futs = [pool.submit(_fold_job, {"data": str(data[0]), "length": data[1], "stride": data[2],
                                                "subject": s, "arch": a, "cfg": cfg1}) for s, a in specs]
                for f in as_completed(futs):
                    r = f.result()
                    runs.append(r)
                    bar.update(1, f"{r['arch']} s{r['subject']} {r['train_s']:.0f}s")
        finally:
            bar.close()
    results: dict[str, Any] = {"folds": [], "models": {}}
    for s in subjects:
        fold: dict[str, Any] = {"subject": s}
        for r in runs:
            if r["subject"] == s:
                fold["n_test"] = r["n_test"]
                fold[r["arch"]] = {k: r[k] for k in ("left", "right", "task", "loss_first", "loss_last", "train_s")}
        results["folds"].append(fold)
    for a in archs:
        mine = [r for r in runs if r["arch"] == a]
        arr = {k: np.array([r[k] for r in mine]) for k in ("left", "right", "task")}
        results["models"][a] = {k: {"mean": float(v.mean()), "std": float(v.std())} for k, v in arr.items()}
        results["models"][a]["train_s"] = round(sum(r["train_s"] for r in mine), 1)
    results["wall_s"] = round(time.perf_counter() - t0, 1)
    results["n_folds"] = len(subjects)
    results["jobs"] = jobs
    results["config"] = asdict(cfg)
    return results


def format_table(results: dict) -> str:
    """A Markdown table shaped like the paper's Table IV (mean (std) macro F1 over folds)."""
    lines = ["| Model | Action L | Action R | Task |", "|---|---|---|---|"]
    for a, m in results["models"].items():
        cells = [f"{m[k]['mean']:.3f} ({m[k]['std']:.3f})" for k in ("left", "right", "task")]
        lines.append(f"| {MODEL_TITLES.get(a, a)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


# --- checkpoints -----------------------------------------------------------------------------


def card_path(weights: str | Path) -> Path:
    return Path(weights).with_suffix(".json")


def save_checkpoint(model: IntentionModel, path: str | Path, card: dict) -> tuple[Path, Path]:
    """Weights as a plain ``state_dict`` (tensors only) and a JSON model card next to it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(model.state_dict(), path)
    full = {"format": "subta-intention-checkpoint/1", "arch": model.arch, "model_config": model.config(),
            "weights": path.name, "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "torch": torch.__version__, **card}
    cp = card_path(path)
    cp.write_text(json.dumps(full, indent=2, default=_json_default) + "\n", encoding="utf-8")
    return path, cp


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return str(o)


def load_checkpoint(path: str | Path) -> tuple[IntentionModel, dict]:
    """Rebuild a model from its card and load its weights with ``weights_only=True``."""
    path = Path(path)
    hint = "train one with `subta intention train --data DIR --output PATH.pt`"
    if not path.exists():
        raise UserError("intention checkpoint not found", file=str(path), hint=hint)
    cp = card_path(path)
    if not cp.exists():
        raise UserError("model card missing next to the checkpoint (same name, .json)", file=str(cp), hint=hint)
    try:
        card = json.loads(cp.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise UserError(f"corrupt model card: {exc.msg}", file=str(cp), line=exc.lineno) from None
    for key in ("arch", "model_config"):
        if key not in card:
            raise UserError(f"model card lacks '{key}'", file=str(cp), field=key)
    model = build_model(card["arch"], **card["model_config"])
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
        model.load_state_dict(state)
    except Exception as exc:  # noqa: BLE001 - corrupt or mismatched weights are a user problem
        raise UserError(f"cannot load weights ({type(exc).__name__}: {str(exc)[:200]})", file=str(path),
                        hint=hint) from None
    model.eval()
    return model, card
