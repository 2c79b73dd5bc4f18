"""Intention estimator speed: batch-1 inference latency and training throughput, one CPU thread.

    .venv/bin/python benchmarks/bench_intention.py [--models gnn,har,hier,cnn] [--blocks 5] [--iters 500]

Inference: one 3 s window (60 ticks, 2 hands, --blocks blocks) per call in
``torch.inference_mode``, as the ``gnn`` intention plugin calls it each tick; p50 and
p99 over --iters calls after a warm-up. Training: forward, backward and an Adam step on
batches of 64 windows with the training losses; windows per second.
Target: gnn p50 <= 1 ms.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "plugins"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default="gnn,har,hier,cnn")
    ap.add_argument("--blocks", type=int, default=5)
    ap.add_argument("--iters", type=int, default=500)
    ap.add_argument("--train-batches", type=int, default=20)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)

    import numpy as np
    import torch

    from subta_learning.models import build_model
    from subta_learning.train import IntentionLoss

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    n = args.blocks
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), {n} blocks, window 60")
    print(f"{'model':6} {'params':>8} {'eager p50':>10} {'p99 ms':>8} {'traced p50':>11} {'p99 ms':>8} "
          f"{'train win/s':>12}")

    def latency(fn, h, b, m):
        ts = []
        with torch.inference_mode():
            for _ in range(50):
                fn(h, b, m)
            for _ in range(args.iters):
                t0 = time.perf_counter()
                fn(h, b, m)
                ts.append(time.perf_counter() - t0)
        return [float(np.percentile(ts, q)) * 1e3 for q in (50, 99)]

    for arch in args.models.split(","):
        model = build_model(arch, n_tasks=8).eval()
        h, b, m = torch.randn(1, 60, 2, 7), torch.randn(1, 60, n, 7), torch.ones(1, n, dtype=torch.bool)
        p50, p99 = latency(model, h, b, m)
        with warnings.catch_warnings(), torch.no_grad():  # what the gnn plugin runs (params.jit)
            warnings.simplefilter("ignore")
            traced = torch.jit.freeze(torch.jit.trace(model, (h, b, m), strict=False))
        t50, t99 = latency(traced, h, b, m)
        model.train()
        bs = 64
        hb, bb, mb = torch.randn(bs, 60, 2, 7), torch.randn(bs, 60, n, 7), torch.ones(bs, n, dtype=torch.bool)
        task, left, right = torch.randint(0, 2, (bs, 8)).float(), torch.randint(0, 9, (bs,)), torch.randint(0, 9, (bs,))
        crit = IntentionLoss(torch.ones(8), torch.ones(9), torch.ones(9))
        opt = torch.optim.Adam(model.parameters(), lr=1e-3)
        for i in range(args.train_batches + 3):
            if i == 3:
                t0 = time.perf_counter()
            loss = crit(model(hb, bb, mb), task, left, right)["loss"]
            opt.zero_grad()
            loss.backward()
            opt.step()
        wps = bs * args.train_batches / (time.perf_counter() - t0)
        params = sum(p.numel() for p in model.parameters())
        print(f"{arch:6} {params:8d} {p50:10.3f} {p99:8.3f} {t50:11.3f} {t99:8.3f} {wps:12.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
