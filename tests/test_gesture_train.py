"""`cellsim train gesture` resumes after an interruption and gives the detectors an uninterrupted run gives."""
import json

import pytest

from cellsim.apps.gesture import data
from cellsim.apps.gesture import train as T

SMALL = dict(detectors=["palm"], stages=3, pool=300, hands=60, n_neg=150, max_weak=6, progress=False)


def _interrupt(monkeypatch, at: int) -> None:
    """Ctrl-C while mining the ``at``-th stage's negatives (``mine_negatives`` is called once a stage)."""
    real, calls = T.mine_negatives, []

    def interrupted(*a, **k):
        calls.append(1)
        if len(calls) == at:
            raise KeyboardInterrupt
        return real(*a, **k)
    monkeypatch.setattr(T, "mine_negatives", interrupted)


def test_an_interrupted_training_resumes_to_the_same_detector(cell, device, tmp_path, monkeypatch):
    whole = tmp_path / "whole"
    T.train_all(cell, whole, device=device, **SMALL)
    assert not (whole / ".train-gesture.json").exists() and not (whole / ".palm.checkpoint.json").exists()
    want = json.loads((whole / "palm.cascade.json").read_text())
    assert len(want["stages"]) == 3

    cut = tmp_path / "cut"
    real = T.mine_negatives
    _interrupt(monkeypatch, 3)
    with pytest.raises(KeyboardInterrupt):
        T.train_all(cell, cut, device=device, **SMALL)
    ck = json.loads((cut / ".palm.checkpoint.json").read_text())
    assert ck["stage"] == 2 and not (cut / "palm.cascade.json").exists()
    monkeypatch.setattr(T, "mine_negatives", real)

    T.train_all(cell, cut, device=device, **SMALL)
    got = json.loads((cut / "palm.cascade.json").read_text())
    assert got == want                               # stage for stage, weight for weight
    assert not (cut / ".palm.checkpoint.json").exists()

    # a finished detector is not trained again when the same run is started after a later interruption
    (cut / ".train-gesture.json").write_text(json.dumps({"key": {**{k: v for k, v in SMALL.items() if k != "progress"},
                                                                  "max_weak": {"palm": SMALL["max_weak"]},
                                                                  "min_tpr": T.MIN_TPR, "seed": 0, "machine": cell.name,
                                                                  "varied": True, "cross": True,
                                                                  "mine_scale": T.MINE_SCALE,
                                                                  "photographs": T.photographs_key(data.TRAIN_PHOTOS)},
                                                          "done": ["palm"]}))
    monkeypatch.setattr(T, "mine_negatives", lambda *a, **k: pytest.fail("retrained a finished detector"))
    T.train_all(cell, cut, device=device, **SMALL)


def test_a_checkpoint_mined_from_other_photographs_is_not_resumed(cell, device, tmp_path, monkeypatch):
    """A training interrupted, then started again after the training photographs changed (a round that adds
    photographs), starts over: its first stages' negatives came from the other set. (The run's key names the
    photographs, and the positives' backgrounds, hashed in the checkpoint's key, come from them too; the test
    fails with both removed.) The file it writes says which photographs trained it."""
    out, two = tmp_path / "o", {**SMALL, "stages": 2}
    real, calls = T.mine_negatives, []
    _interrupt(monkeypatch, 2)
    with pytest.raises(KeyboardInterrupt):
        T.train_all(cell, out, device=device, **two)
    assert json.loads((out / ".palm.checkpoint.json").read_text())["stage"] == 1
    fewer = data.TRAIN_PHOTOS[:-1]
    monkeypatch.setattr(data, "TRAIN_PHOTOS", fewer)
    monkeypatch.setattr(T, "mine_negatives", lambda *a, **k: calls.append(1) or real(*a, **k))
    T.train_all(cell, out, device=device, **two)
    assert len(calls) == 2                           # both stages mined again, not only the second
    meta = json.loads((out / "palm.cascade.json").read_text())["meta"]
    assert meta["training_photographs"] == len(fewer)
    assert meta["training_photographs_sha1"] == T.photographs_key(fewer) != T.photographs_key(fewer + ("x",))


def test_a_checkpoint_of_another_training_is_not_resumed(cell, device, tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / ".palm.checkpoint.json").write_text(json.dumps({"key": {"name": "palm", "pool": 1}, "stage": 2}))
    T.train_all(cell, out, device=device, **{**SMALL, "stages": 1})
    c = json.loads((out / "palm.cascade.json").read_text())
    assert len(c["stages"]) == 1 and c["meta"]["feature_pool"] == 300


def test_the_default_training_is_what_the_shipped_detectors_were_trained_with(cell, tmp_path, monkeypatch):
    """`cellsim train gesture` with no options trains the shipped detectors' settings (their files' meta:
    2,500 positives a hand shape; 18 stages at most for a hand shape, 16 for the face, a detector stopping
    earlier only when its negatives run out; 80 weak classifiers a stage at most for the V sign, 40 for the
    others; today's training photographs), not shallower ones over them."""
    from cellsim.apps.gesture.app import detectors
    from cellsim.cli import build_parser
    for c in detectors():
        assert len(c.meta["stages"]) <= T.SHIPPED_STAGES[c.name], c.name
        assert len(c.meta["stages"]) == T.SHIPPED_STAGES[c.name] or c.meta["stages"][-1]["negatives"] < 2000
        if c.name != "face":
            assert c.meta["positives"] == T.SHIPPED_POSITIVES
        # trained on today's photographs: the defaults would retrain it on the same set
        assert c.meta["training_photographs_sha1"] == T.photographs_key(data.TRAIN_PHOTOS), c.name
        assert max(s["weak"] for s in c.meta["stages"]) <= T.SHIPPED_MAX_WEAK[c.name] == c.meta["max_weak"]
    args = build_parser().parse_args(["train", "gesture"])
    assert args.stages is None and args.positives == T.SHIPPED_POSITIVES
    seen = {}

    def fake_cascade(name, pos, negatives_fn, *, stages, max_weak, **kw):
        seen[name] = (stages, len(pos), max_weak)
        raise KeyboardInterrupt                      # stop before any training
    monkeypatch.setattr(T, "train_cascade", fake_cascade)
    monkeypatch.setattr(data, "positives", lambda name, n, *a, **k: [None] * n)   # no rendering
    for name in ("vsign", "face"):
        with pytest.raises(KeyboardInterrupt):
            T.train_all(cell, tmp_path / name, detectors=[name], progress=False, cross=False)
    assert seen == {"vsign": (18, 2500, 80), "face": (16, 2500, 40)}


def test_the_stage_options_set_every_stage(cell, device, tmp_path, monkeypatch):
    """`--max-weak` caps each stage's weak classifiers and `--min-hit-rate` is the share of the training
    hands each stage passes: from the command line to the training, and in the stages trained."""
    from cellsim.cli import main
    seen = {}

    def fake_all(machine, out, **kw):
        seen.update(kw)
        return {}
    monkeypatch.setattr(T, "train_all", fake_all)
    assert main(["train", "gesture", "--detector", "vsign", "--max-weak", "7", "--min-hit-rate", "0.99",
                 "--out", str(tmp_path / "cli")]) == 0
    assert seen["max_weak"] == 7 and seen["min_tpr"] == 0.99
    main(["train", "gesture", "--detector", "vsign", "--out", str(tmp_path / "cli")])
    assert seen["max_weak"] is None and seen["min_tpr"] == T.MIN_TPR     # None: the shipped detectors'
    monkeypatch.undo()
    out = tmp_path / "o"
    T.train_all(cell, out, device=device, **{**SMALL, "stages": 2, "max_weak": 2, "min_tpr": 0.7})
    log = json.loads((out / "palm.cascade.json").read_text())["meta"]["stages"]
    assert len(log) == 2 and all(s["weak"] <= 2 for s in log)
    # every stage passes at least 0.7 of the 60 hands; two weak classifiers' scores tie often, so a stage can
    # pass more, but one set at the default (0.995) would pass at least 59 of the 60 (0.983)
    assert all(s["tpr"] >= 0.7 for s in log) and min(s["tpr"] for s in log) < 0.9, log
