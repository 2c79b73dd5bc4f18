"""The clearance guard keeps the arms apart and off the table without freezing one for good."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pybullet")

from subta.config.loader import load_config  # noqa: E402
from subta.contracts import HANDS  # noqa: E402
from subta.plugins.manager import get_manager  # noqa: E402
from subta.session.recorder import read_log  # noqa: E402
from subta.session.runner import run_session  # noqa: E402


def _longest_freeze_s(df, hand: str, rate_hz: float) -> float:
    """Longest stretch in which ``hand``'s EE moved less than 2 mm in total while its
    command was more than 5 cm away (the arm held, the person asking it to move)."""
    ee = df[[f"{hand}.ee.x", f"{hand}.ee.y", f"{hand}.ee.z"]].to_numpy()
    cmd = df[[f"{hand}.ee_cmd.x", f"{hand}.ee_cmd.y", f"{hand}.ee_cmd.z"]].to_numpy()
    far = np.linalg.norm(cmd - ee, axis=1) > 0.05
    best = run = 0
    anchor = None
    for i in range(len(ee)):
        if far[i] and anchor is not None and np.linalg.norm(ee[i] - ee[anchor]) < 0.002:
            run += 1
        else:
            run = 0
            anchor = i if far[i] else None
        best = max(best, run)
    return best / rate_hz


def test_an_elbow_on_the_table_does_not_freeze_the_arm(tmp_path):
    # M1 bridge seed 12: a leg toppled forward, out of easy reach; going for it, the right
    # arm pitched its shoulder to the limit and laid its elbow on the table. Every straight
    # joint move from there grazed the table, so the guard held the arm for the remaining
    # 140 s of the session (before the shoulder-up and toward-home ways out existed).
    rc = load_config("configs/m1.yaml", [], {"task": "bridge", "seed": 12, "timeout_s": 70.0,
                                             "output": str(tmp_path / "out")})
    res = run_session(rc, get_manager())
    df = read_log(res.output_dir).to_pandas()
    frozen = {h: _longest_freeze_s(df, h, rc.config.rate_hz) for h in HANDS}
    assert max(frozen.values()) < 15.0, frozen
