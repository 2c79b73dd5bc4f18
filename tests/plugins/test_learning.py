"""The learning plugin: dataset layout, windows, models, losses, training, checkpoints, plugins.

The data here is synthetic (written by ``_fake_dataset`` below in the dataset's layout):
hands move in a direction that depends on the current action, and blocks sit in a
layout that depends on the task, so the labels are learnable in a few epochs.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

try:
    import subta_learning  # noqa: F401
except ImportError:  # not yet in the editable install's package map
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "plugins"))

from subta.contracts import ACTIONS, HANDS  # noqa: E402
from subta_learning import dataset as ds  # noqa: E402

TASKS = ["arch", "bridge", "frame", "horse", "pyramid", "snake", "tower", "tuningfork-ly"]
N_BLOCKS = {"arch": 3, "bridge": 5, "frame": 4, "horse": 5, "pyramid": 4, "snake": 4, "tower": 4,
            "tuningfork-ly": 4}
OVERLAP = {t: [t] for t in TASKS} | {"bridge": ["bridge", "arch"], "horse": ["horse", "arch"]}
DIRS = np.array([[0, 0, 0], [0, 0, -1], [0, 0, 1], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0],
                 [1, 1, 0], [-1, -1, 0]], dtype=float)  # hand direction per action


def _fake_log(rng: np.random.Generator, task: str, n_ticks: int):
    """A session tick log (the recorder's columns) with plausible, learnable motion."""
    import pyarrow as pa

    k = TASKS.index(task)
    cols: dict = {"tick": np.arange(1, n_ticks + 1), "t_s": np.arange(1, n_ticks + 1) / 20.0}
    for hi, h in enumerate(HANDS):
        labels, pos = [], []
        p = np.array([0.4, 0.25 * (1 if hi == 0 else -1), 0.2])
        a = 0
        for t in range(n_ticks):
            if t % 40 == 0:
                a = int(rng.integers(len(ACTIONS)))
            p = p + DIRS[a] * 0.01 + rng.normal(0, 0.001, 3)
            labels.append(ACTIONS[a])
            pos.append(p.copy())
        pos = np.array(pos)
        for j, key in enumerate("xyz"):
            cols[f"{h}.hand.{key}"] = pos[:, j]
            cols[f"{h}.ee.{key}"] = pos[:, j]
        for key, v in zip(("qx", "qy", "qz", "qw"), (1.0, 0.0, 0.0, 0.0), strict=True):
            cols[f"{h}.hand.{key}"] = np.full(n_ticks, v)
            cols[f"{h}.ee.{key}"] = np.full(n_ticks, v)
        cols[f"{h}.label"] = pa.array(labels)
    cols["task_label"] = pa.array([task] * n_ticks)
    for i in range(N_BLOCKS[task]):
        base = np.array([0.3 + 0.05 * k, -0.2 + 0.1 * i, 0.025 + 0.02 * (k % 3)])
        xyz = base + rng.normal(0, 0.002, (n_ticks, 3))
        for pre in ("block", "tracked"):
            for j, key in enumerate("xyz"):
                cols[f"{pre}.b{i}.{key}"] = xyz[:, j]
            for key, v in zip(("qx", "qy", "qz", "qw"), (0.0, 0.0, 0.0, 1.0), strict=True):
                cols[f"{pre}.b{i}.{key}"] = np.full(n_ticks, v)
    if N_BLOCKS[task] > 0:  # one tracker dropout, filled forward by windows()
        cols["tracked.b0.x"][5] = np.nan
    return pa.table(cols)


def _fake_dataset(root: Path, subjects: int = 3, episodes: int = 8, n_ticks: int = 160, seed: int = 0) -> Path:
    info = ds.new_info(TASKS, {"synthetic": True})
    (root / "meta").mkdir(parents=True, exist_ok=True)
    (root / "meta" / "info.json").write_text(json.dumps(info))
    idx = 0
    for s in range(subjects):
        for e in range(episodes):
            rng = np.random.default_rng([seed, s, e])
            task = TASKS[(e + s) % len(TASKS)]
            log = _fake_log(rng, task, n_ticks)
            table = ds.session_to_episode(log, episode_index=idx, subject=s, task=task, seed=e,
                                          task_names=TASKS, overlap=OVERLAP)
            ds.write_episode(root, table, {"episode_index": idx, "subject": s, "task": task, "seed": e,
                                           "length": n_ticks}, info)
            info = ds.read_info(root)
            idx += 1
    return root


@pytest.fixture(scope="module")
def fake_data(tmp_path_factory) -> Path:
    return _fake_dataset(tmp_path_factory.mktemp("intention") / "data")


# --- import hygiene --------------------------------------------------------------------------


def test_plugin_import_does_not_import_torch():
    import subprocess

    plugins = str(Path(__file__).resolve().parents[2] / "plugins")
    code = (f"import sys; sys.path.insert(0, {plugins!r}); import subta_learning, subta_learning.dataset, "
            "subta_learning.cli, subta_learning.oracle; print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# --- dataset ---------------------------------------------------------------------------------


def test_dataset_layout_round_trip_pyarrow(fake_data):
    import pyarrow.parquet as pq

    info = ds.read_info(fake_data)
    files = ds.episode_files(fake_data)
    assert len(files) == info["total_episodes"] == 24
    assert files[0].relative_to(fake_data).as_posix() == "data/chunk-000/episode_000000.parquet"
    assert info["fps"] == 20 and info["action_names"] == list(ACTIONS) and info["task_names"] == TASKS
    lines = (fake_data / "meta" / "episodes.jsonl").read_text().splitlines()
    assert [json.loads(x)["episode_index"] for x in lines] == list(range(24))
    t = pq.read_table(files[0])
    assert set(info["features"]) == set(t.column_names)
    for c in ("episode_index", "frame_index", "timestamp", "subject", "task", "n_blocks", "left_action",
              "right_action", *info["groups"]["hands"], *info["groups"]["blocks"],
              *info["groups"]["task_multi_hot"]):
        assert c in t.column_names
    assert t.column("task")[0].as_py() == "arch" and t.column("n_blocks")[0].as_py() == 3
    assert np.isnan(t.column("block.4.x").to_numpy()).all()  # padded slot
    assert t.column("task.arch")[0].as_py() == 1 and t.column("task.horse")[0].as_py() == 0
    horse = pq.read_table(fake_data / "data" / "chunk-000" / "episode_000003.parquet")
    assert horse.column("task")[0].as_py() == "horse"
    assert horse.column("task.horse")[0].as_py() == 1 and horse.column("task.arch")[0].as_py() == 1
    whole = pq.read_table(fake_data / "data")  # the folder reads as one table
    assert whole.num_rows == info["total_frames"] == 24 * 160


def test_dataset_opens_with_pandas(fake_data):
    pd = pytest.importorskip("pandas")
    df = pd.read_parquet(ds.episode_files(fake_data)[0])
    assert len(df) == 160 and df["left_action"].between(0, 8).all()


def test_windows_count_and_shapes(fake_data):
    w = ds.windows(fake_data, length=60, stride=20)
    per_episode = (160 - 60) // 20 + 1
    assert len(w) == 24 * per_episode
    assert w.hands.shape == (len(w), 60, 2, 7) and w.blocks.shape == (len(w), 60, 5, 7)
    assert w.block_mask.shape == (len(w), 5) and w.task.shape == (len(w), 8)
    assert np.isfinite(w.hands).all() and np.isfinite(w.blocks).all()
    assert w.block_mask[0].tolist() == [True, True, True, False, False]
    assert sorted(set(w.subject.tolist())) == [0, 1, 2]
    # labels are those of the window's last tick
    t = ds.read_episode(ds.episode_files(fake_data)[0])
    assert w.left[1] == t.column("left_action")[20 + 59].as_py()
    assert len(ds.window_starts(59, 60, 20)) == 0 and len(ds.window_starts(60, 60, 20)) == 1


def test_plan_cycles_tasks_and_randomises_seeds():
    plan = ds.plan_episodes([0, 1], 8, TASKS, seed=0)
    assert [p.task for p in plan[:8]] == TASKS
    assert plan[8].task == TASKS[1] and plan[8].subject == 1
    assert len({p.seed for p in plan}) == 16


# --- models ----------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [3, 5])
def test_gnn_has_n_plus_2_nodes(n):
    from subta_learning.models import build_model

    m = build_model("gnn", n_tasks=8).eval()
    h, b = torch.randn(4, 60, 2, 7), torch.randn(4, 60, n, 7)
    mask = torch.ones(4, n, dtype=torch.bool)
    out = m(h, b, mask, return_graph=True)
    assert out["nodes"].shape == (4, n + 2, 32)
    assert out["adj"].shape == (4, n + 2, n + 2)
    assert out["task"].shape == (4, 8) and out["left"].shape == (4, 9) and out["right"].shape == (4, 9)


def test_adjacency_symmetric_and_attention_rows_sum_to_one():
    from subta_learning.models import attention_adjacency, build_model

    m = build_model("gnn", n_tasks=8).eval()
    mask = torch.tensor([[True, True, True, False, False]] * 2)
    with torch.no_grad():
        nodes, attn, adj, node_mask = m.graph(torch.randn(2, 60, 2, 7), torch.randn(2, 60, 5, 7), mask)
    assert torch.allclose(adj, adj.transpose(1, 2))
    real = node_mask[0]
    assert torch.allclose(attn[:, real].sum(-1), torch.ones(2, int(real.sum())), atol=1e-5)
    assert float(attn[:, :, ~real].abs().sum()) == 0.0 and float(attn[:, ~real].abs().sum()) == 0.0
    a2, _ = attention_adjacency(torch.randn(3, 4, 8), torch.ones(3, 4, dtype=torch.bool))
    assert torch.allclose(a2.sum(-1), torch.ones(3, 4), atol=1e-5)


def test_tape_frequencies_scaled_by_d_over_len():
    from subta_learning.models import TAPE

    pe = TAPE(32, 15).pe
    assert pe.shape == (15, 32)
    assert torch.allclose(pe[3, 0], torch.sin(torch.tensor(3.0 * 32 / 15)))
    assert torch.allclose(pe[3, 1], torch.cos(torch.tensor(3.0 * 32 / 15)))


@pytest.mark.parametrize("arch", ["cnn", "har", "hier"])
def test_baselines_shapes(arch):
    from subta_learning.models import build_model

    m = build_model(arch, n_tasks=8)
    out = m(torch.randn(2, 60, 2, 7), torch.randn(2, 60, 4, 7), torch.ones(2, 4, dtype=torch.bool))
    assert {k: tuple(v.shape) for k, v in out.items()} == {"task": (2, 8), "left": (2, 9), "right": (2, 9)}


# --- losses ----------------------------------------------------------------------------------


def test_focal_loss_is_ce_for_gamma_0_alpha_1():
    from subta_learning.train import focal_loss

    logits, target = torch.randn(16, 9), torch.randint(0, 9, (16,))
    ce = torch.nn.functional.cross_entropy(logits, target)
    assert torch.allclose(focal_loss(logits, target, gamma=0.0, alpha=1.0), ce, atol=1e-6)
    assert torch.allclose(focal_loss(logits, target, gamma=0.0, alpha=torch.ones(9)), ce, atol=1e-6)
    assert torch.allclose(focal_loss(logits, target, gamma=0.0, alpha=None), ce, atol=1e-6)
    # gamma > 0 down-weights easy examples: never above CE
    assert float(focal_loss(logits, target, gamma=2.0)) <= float(ce)
    # p_t is the softmax probability (alpha applied outside (1-p_t)^gamma)
    alpha = torch.rand(9) + 0.5
    p = torch.softmax(logits, -1)[torch.arange(16), target]
    ref = (-(alpha[target]) * (1 - p) ** 2 * torch.log(p)).mean()
    assert torch.allclose(focal_loss(logits, target, 2.0, alpha), ref, atol=1e-6)


def test_pos_weight_is_negatives_over_positives():
    from subta_learning.train import class_alpha, pos_weight

    y = np.array([[1, 0, 0], [1, 1, 0], [0, 0, 0], [1, 0, 0]])
    assert pos_weight(y).tolist() == pytest.approx([1 / 3, 3.0, 1.0])  # no positives -> 1
    a = class_alpha(np.array([0, 0, 0, 1]), 3)
    assert a.tolist() == pytest.approx([4 / 6, 2.0, 1.0])


def test_macro_f1():
    from subta_learning.train import macro_f1, multilabel_macro_f1

    assert macro_f1([0, 1, 1], [0, 1, 1], 9) == 1.0
    assert macro_f1([0, 0], [1, 1], 9) == 0.0
    assert multilabel_macro_f1(np.array([[1, 0], [0, 1]]), np.array([[0.9, 0.2], [0.1, 0.7]])) == 1.0


# --- training, evaluation, checkpoints -------------------------------------------------------


def test_training_lowers_loss_and_beats_chance(fake_data):
    from dataclasses import replace

    from subta_learning.train import PRESETS, fit, predict

    w = ds.windows(fake_data)
    train, test = w.subset(np.flatnonzero(w.subject != 2)), w.subset(np.flatnonzero(w.subject == 2))
    model, hist = fit("gnn", train, replace(PRESETS["ci"], epochs=8))
    assert hist[-1] < hist[0]
    p = predict(model, test)
    chance_action = 1.0 / len(ACTIONS)
    acc_l = float((p["left"].argmax(1) == test.left).mean())
    acc_r = float((p["right"].argmax(1) == test.right).mean())
    assert acc_l > chance_action and acc_r > chance_action
    majority = max(np.bincount(test.left).max(), np.bincount(test.right).max()) / len(test)
    assert max(acc_l, acc_r) > majority
    # the most probable task is one of the window's labels more often than a random pick would be
    top1 = float(test.task[np.arange(len(test)), p["task"].argmax(1)].mean())
    assert top1 > float(test.task.sum(1).mean()) / len(TASKS)


def test_loso_and_table(fake_data):
    from subta_learning.train import PRESETS, format_table, loso

    w = ds.windows(fake_data)
    res = loso(w, ["cnn"], PRESETS["ci"], folds=2, progress=False)
    assert res["n_folds"] == 2 and set(res["models"]["cnn"]) >= {"left", "right", "task"}
    table = format_table(res)
    assert table.splitlines()[0] == "| Model | Action L | Action R | Task |"
    assert "Naive CNN" in table


def test_checkpoint_roundtrip_weights_only(fake_data, tmp_path):
    from dataclasses import replace

    from subta_learning.train import PRESETS, fit, load_checkpoint, save_checkpoint

    w = ds.windows(fake_data)
    model, _ = fit("gnn", w.subset(np.arange(40)), replace(PRESETS["ci"], epochs=1))
    pt, card = save_checkpoint(model, tmp_path / "gnn.pt", {"task_names": TASKS, "action_names": list(ACTIONS),
                                                             "command": "test"})
    state = torch.load(pt, weights_only=True)
    assert all(isinstance(v, torch.Tensor) for v in state.values())
    loaded, meta = load_checkpoint(pt)
    assert meta["arch"] == "gnn" and json.loads(card.read_text())["command"] == "test"
    x = (torch.from_numpy(w.hands[:3]), torch.from_numpy(w.blocks[:3]), torch.from_numpy(w.block_mask[:3]))
    with torch.no_grad():
        a, b = model(*x), loaded(*x)
    for k in ("task", "left", "right"):
        assert torch.allclose(a[k], b[k])


def test_gnn_plugin_missing_checkpoint_is_user_error(tmp_path):
    from subta.errors import UserError
    from subta_learning.intention import GnnIntention
    from subta_learning.plugin_params import GnnIntentionParams

    with pytest.raises(UserError, match="intention checkpoint not found") as exc:
        GnnIntention(GnnIntentionParams(checkpoint=str(tmp_path / "nope.pt")))
    assert "subta intention train" in exc.value.render()


def _world(tick: int, labels: dict | None = None):
    from subta.contracts import HandInput, OperatorOutput, TrackedBlock, WorldState
    from subta.geometry import Pose

    hands = {h: HandInput(Pose((0.4 + 0.001 * tick, 0.2 * (1 if h == "left" else -1), 0.2), (1, 0, 0, 0)), 0.0)
             for h in HANDS}
    blocks = {f"b{i}": TrackedBlock(Pose((0.3, -0.2 + 0.1 * i, 0.025))) for i in range(3)}
    return WorldState(tick=tick, t_s=tick / 20, operator=OperatorOutput(hands, labels or {}), blocks=blocks)


def test_gnn_plugin_estimates_from_sliding_window(fake_data, tmp_path):
    from dataclasses import replace

    from subta_learning.intention import GnnIntention
    from subta_learning.plugin_params import GnnIntentionParams
    from subta_learning.train import PRESETS, fit, save_checkpoint

    w = ds.windows(fake_data)
    model, _ = fit("gnn", w.subset(np.arange(40)), replace(PRESETS["ci"], epochs=1))
    pt, _ = save_checkpoint(model, tmp_path / "g.pt", {"task_names": TASKS, "action_names": list(ACTIONS)})
    est = GnnIntention(GnnIntentionParams(checkpoint=str(pt)))
    est.reset(None)
    for t in range(1, 70):
        out = est.estimate(_world(t))
    assert len(est._hands) == 60
    assert out["source"] == "gnn" and set(out["task"]) == set(TASKS)
    assert all(0.0 <= p <= 1.0 for p in out["task"].values())
    for h in HANDS:
        assert out[h]["action"] in ACTIONS and sum(out[h]["probs"]) == pytest.approx(1.0, abs=1e-3)
    # the traced model the plugin runs agrees with the eager one
    x = (torch.from_numpy(np.stack(est._hands)[None]), torch.from_numpy(np.stack(est._blocks)[None]),
         torch.ones(1, 3, dtype=torch.bool))
    with torch.no_grad():
        eager = torch.softmax(model(*x)["left"], -1)[0]
    assert eager.tolist() == pytest.approx(out["left"]["probs"], abs=1e-3)


def test_oracle_plugin_output():
    from subta.contracts import SessionContext
    from subta.tasks.library import TaskLibrary
    from subta_learning.oracle import OracleIntention

    task = TaskLibrary().get("horse")
    ctx = SessionContext(task=task, mode="m3", seed=0, rate_hz=20.0, retarget=None)
    o = OracleIntention()
    o.reset(ctx)
    out = o.estimate(_world(1, {"left": "idle", "right": "pick-up"}))
    assert out["source"] == "oracle"
    assert out["task"]["horse"] == 1.0 and out["task"]["arch"] == 1.0 and out["task"]["tower"] == 0.0
    assert out["left"] == {"action": "idle", "probs": [1.0] + [0.0] * 8, "source": "oracle"}
    assert out["right"]["action"] == "pick-up" and out["right"]["probs"][ACTIONS.index("pick-up")] == 1.0


def test_plugin_registers_components():
    import subta_learning
    from subta.plugins.manager import PluginManager

    pm = PluginManager(autoload=False, extra=[subta_learning])
    assert {"gnn", "oracle"} <= set(pm.components["intention"])
    assert not pm.failures


def test_cli_parsers():
    import argparse

    from subta_learning.cli import add_parsers

    p = argparse.ArgumentParser()
    add_parsers(p.add_subparsers(dest="command", required=True))
    a = p.parse_args(["dataset", "generate", "-o", "x", "--subjects", "2", "--episodes", "3"])
    assert a.fn.__name__ == "cmd_dataset_generate" and a.subjects == 2
    a = p.parse_args(["intention", "evaluate", "--data", "d", "--preset", "ci"])
    assert a.fn.__name__ == "cmd_intention_evaluate" and a.models == "cnn,hier,har,gnn"
    a = p.parse_args(["intention", "train", "--data", "d", "-o", "m.pt"])
    assert a.fn.__name__ == "cmd_intention_train"
    a = p.parse_args(["intention", "score", "--checkpoint", "m.pt", "--data", "d"])
    assert a.fn.__name__ == "cmd_intention_score" and a.window is None


def test_intention_score_gives_the_checkpoints_f1_on_a_dataset(fake_data, tmp_path, capsys):
    """`subta intention score` scores a saved checkpoint on a dataset with the training code's own
    macro F1; a dataset of other tasks is a user error naming it."""
    from dataclasses import replace

    from subta.cli.main import main
    from subta_learning.train import PRESETS, fit, predict, save_checkpoint, scores

    w = ds.windows(fake_data)
    model, _ = fit("gnn", w.subset(np.flatnonzero(w.subject != 2)), replace(PRESETS["ci"], epochs=2))
    pt, _card = save_checkpoint(model, tmp_path / "m.pt", {"task_names": TASKS, "action_names": list(ACTIONS),
                                                            "window": {"length": 60, "stride": 20}})
    out = tmp_path / "score.json"
    assert main(["intention", "score", "--checkpoint", str(pt), "--data", str(fake_data), "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    want = scores(w, predict(model, w))
    assert res["windows"] == len(w) and res["window"] == {"length": 60, "stride": 20}
    assert res["macro_f1"] == pytest.approx(want)
    p = predict(model, w)
    for hand in ("left", "right"):
        truth, pred = getattr(w, hand), p[hand].argmax(1)
        assert res["actions"][hand]["top1"] == pytest.approx(float((pred == truth).mean()))
        # every action in the truth has a recall; one never in the truth has none
        assert set(res["actions"][hand]["recall"]) == {ACTIONS[i] for i in set(truth.tolist())}
        i = int(truth[0])
        assert res["actions"][hand]["recall"][ACTIONS[i]] == pytest.approx(float((pred[truth == i] == i).mean()))
    assert f"left {want['left']:.3f}" in capsys.readouterr().out
    other = _fake_dataset(tmp_path / "other", subjects=1, episodes=2)
    info = json.loads((other / "meta" / "info.json").read_text())
    info["task_names"] = list(reversed(info["task_names"]))
    (other / "meta" / "info.json").write_text(json.dumps(info))
    assert main(["intention", "score", "--checkpoint", str(pt), "--data", str(other)]) == 2
    assert "task_names" in capsys.readouterr().err


def test_generate_runs_real_sessions(tmp_path):
    pytest.importorskip("pybullet")
    out = tmp_path / "real"
    info = ds.generate([1], 1, out, tasks=["arch"], seed=3, progress=False, sets=["timeout_s=4"])
    assert info["total_episodes"] == 1 and info["subjects"] == [1]
    assert info["generator"]["tasks"] == ["arch"] and "subta_version" in info
    t = ds.read_episode(ds.episode_files(out)[0])
    assert t.num_rows == 80 and t.column("n_blocks")[0].as_py() == 3
    assert t.column("task.arch")[0].as_py() == 1
    assert np.isfinite(t.column("hand.left.x").to_numpy()).all()
    assert len(ds.windows(out)) == 2
    again = ds.generate([1], 1, out, tasks=["arch"], seed=3, progress=False, sets=["timeout_s=4"])
    assert again["total_episodes"] == 1  # resumed: nothing left to do
    from subta.errors import UserError

    with pytest.raises(UserError, match="other settings"):
        ds.generate([1], 1, out, tasks=["arch"], seed=4, progress=False, sets=["timeout_s=4"])


def test_committed_checkpoint_loads():
    from subta_learning.plugin_params import DEFAULT_CHECKPOINT
    from subta_learning.train import load_checkpoint

    if not DEFAULT_CHECKPOINT.exists():
        pytest.skip("no committed checkpoint yet")
    model, card = load_checkpoint(DEFAULT_CHECKPOINT)
    assert card["arch"] == "gnn" and card["task_names"] and len(card["action_names"]) == len(ACTIONS)
    out = model(torch.zeros(1, 60, 2, 7), torch.zeros(1, 60, 4, 7), torch.ones(1, 4, dtype=torch.bool))
    assert out["task"].shape == (1, len(card["task_names"]))
