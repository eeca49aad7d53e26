"""Run-directory output: metrics.jsonl, TensorBoard, truncate, mp4, PNG grid, curves, tables, progress."""
import gzip
import io
import json
import os

import cv2
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_infopower.train import logs
from mjx_infopower.train import plots
from mjx_infopower.train import progress


def test_logger_writes_strict_jsonl_and_tensorboard(tmp_path):
    with logs.RunLogger(str(tmp_path)) as logger:
        for step in (1000, 2000):
            for seed in (0, 1):
                logger.write({"seed": np.int32(seed), "env_steps": jnp.asarray(step),
                              "eval/return": jnp.float32(step / 10 + seed), "loss/kl": np.float64(0.5),
                              "sim": float("nan"), "per_env": np.array([1.0, 2.0]), "task": "walker-walk",
                              "ok": np.bool_(True), "train/return": None})
    lines = (tmp_path / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == 4
    first = json.loads(lines[0], parse_constant=lambda c: pytest.fail(f"non-strict JSON {c}"))
    assert first == {"seed": 0, "env_steps": 1000, "eval/return": 100.0, "loss/kl": 0.5, "sim": None,
                     "per_env": [1.0, 2.0], "task": "walker-walk", "ok": True, "train/return": None}
    assert type(first["seed"]) is int and type(first["env_steps"]) is int
    assert logs.read_metrics(str(tmp_path))[3]["eval/return"] == pytest.approx(201.0)
    tb = logs.read_tensorboard_scalars(str(tmp_path))
    assert tb["eval/return/seed1"] == [(1000, pytest.approx(101.0)), (2000, pytest.approx(201.0))]
    assert [s for s, _ in tb["loss/kl/seed0"]] == [1000, 2000]
    assert np.isnan(tb["sim/seed0"][0][1])  # NaN stays visible in TensorBoard
    assert not any(t.startswith("train/return") for t in tb), sorted(tb)  # None: missing, no point
    assert not any(t.startswith(("task", "per_env", "ok", "seed/", "env_steps")) for t in tb), sorted(tb)
    with logs.RunLogger(str(tmp_path), purge_step=2001) as logger:  # a resume within the same second
        logger.write({"seed": 1, "env_steps": 3000, "eval/return": -1.0})
    tb = logs.read_tensorboard_scalars(str(tmp_path))  # both event files kept (purge is TB's job)
    assert [s for s, _ in tb["eval/return/seed1"]] == [1000, 2000, 3000]


def test_logger_rejects_bad_records(tmp_path):
    logger = logs.RunLogger(str(tmp_path), tensorboard=False)
    with pytest.raises(KeyError, match="env_steps"):
        logger.write({"seed": 0, "eval/return": 1.0})
    with pytest.raises(TypeError, match="'weird'"):
        logger.write({"env_steps": 1, "weird": object()})
    logger.close()
    with pytest.raises(ValueError, match="closed"):
        logger.write({"env_steps": 1})


def test_truncate_and_read_partial_or_corrupt(tmp_path):
    path = tmp_path / "metrics.jsonl"
    with logs.RunLogger(str(tmp_path), tensorboard=False) as logger:
        for step in range(1000, 6000, 1000):
            logger.write({"seed": 0, "env_steps": step, "train/return": step / 1000})
    with open(path, "a") as f:
        f.write('{"seed": 0, "env_steps": 6000, "tra')  # killed mid-write
    assert [r["env_steps"] for r in logs.read_metrics(str(path))] == [1000, 2000, 3000, 4000, 5000]
    assert logs.truncate_metrics(str(tmp_path), 3000) == 3
    assert [r["env_steps"] for r in logs.read_metrics(str(path))] == [1000, 2000, 3000]
    assert path.read_text().endswith("\n")
    with logs.RunLogger(str(tmp_path), tensorboard=False) as logger:  # resume appends
        logger.write({"seed": 0, "env_steps": 4000, "train/return": 4.5})
    assert logs.read_metrics(str(path))[-1]["train/return"] == 4.5
    path.write_text('{"env_steps": 1}\nnot json\n{"env_steps": 2}\n')
    with pytest.raises(ValueError, match=r"metrics.jsonl:2"):
        logs.read_metrics(str(path))
    with pytest.raises(FileNotFoundError):
        logs.read_metrics(str(tmp_path / "nowhere"))


def test_read_gzipped_metrics_and_plot_them(tmp_path):
    # docs/results keeps finished runs' metrics gzipped; they read and plot as the plain file does
    plain = tmp_path / "metrics.jsonl"
    with logs.RunLogger(str(tmp_path), tensorboard=False) as logger:
        for seed in range(2):
            for step in (1000, 2000):
                logger.write({"seed": seed, "env_steps": step, "eval/return": step / 10 + seed})
    packed = tmp_path / "run_metrics.jsonl.gz"
    packed.write_bytes(gzip.compress(plain.read_bytes()))
    assert logs.read_metrics(str(packed)) == logs.read_metrics(str(plain))
    assert len(plots.load_records(str(packed))) == 4
    packed.write_bytes(packed.read_bytes()[:-12])   # cut short: the error names the file
    with pytest.raises(ValueError, match=r"run_metrics.jsonl.gz: not a complete gzip file"):
        logs.read_metrics(str(packed))
    packed.write_bytes(b'{"env_steps": 1}\n')       # not gzip at all
    with pytest.raises(ValueError, match=r"run_metrics.jsonl.gz: not a complete gzip file"):
        logs.read_metrics(str(packed))


def read_video(path) -> list:
    """Every frame of a video file as OpenCV decodes it (BGR uint8 [H, W, 3])."""
    cap = cv2.VideoCapture(str(path))
    assert cap.isOpened(), path
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    cap.release()
    return frames


def test_write_video_frame_count_size_and_colour(tmp_path):
    frames = np.zeros((7, 16, 16, 3), np.uint8)
    frames[..., 0] = 255  # pure red (RGB)
    frames[3, :, :8] = (0, 0, 255)  # left half blue in frame 3
    path = logs.write_video(str(tmp_path / "eval.mp4"), frames, fps=25, scale=4)
    cap = cv2.VideoCapture(path)
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 7
    cap.release()
    read = read_video(path)
    assert len(read) == 7 and read[0].shape == (64, 64, 3)
    assert read[0][..., 2].mean() > 200 and read[0][..., 0].mean() < 60  # BGR: red channel is last
    assert read[3][32, 8, 0] > 150 and read[3][32, 56, 2] > 150  # blue left, red right
    with pytest.raises(ValueError, match="uint8"):
        logs.write_video(str(tmp_path / "bad.mp4"), frames.astype(np.float32))


def test_write_grid_png(tmp_path):
    images = np.stack([np.full((8, 6, 3), 20 * i, np.uint8) for i in range(5)])
    path = logs.write_grid_png(str(tmp_path / "grid.png"), images)
    img = cv2.imread(path)[..., ::-1]
    assert img.shape == (2 * 8 + 3, 3 * 6 + 4, 3)  # 3 columns, 2 rows, 1-pixel white padding
    assert (img[1, 1] == 0).all() and (img[1 + 8 + 1, 1 + 6 + 1] == 80).all()  # images 0 and 4
    assert (img[-2, -2] == 255).all()  # empty sixth cell


def _fake_run(root, name, variant, seeds, offset):
    run = root / name
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"variant": variant, "task": "walker-walk", "agent": {}}))
    with logs.RunLogger(str(run), tensorboard=False) as logger:
        for seed in seeds:
            for step in (10_000, 497_000, 1_007_000):
                logger.write({"seed": seed, "env_steps": step, "eval/return": offset + step / 1000 + 10 * seed,
                              "sim": 0.5 + 0.1 * seed, "fps": 100.0})
    return run


def test_learning_curves_table_and_summary(tmp_path):
    a = _fake_run(tmp_path, "nwj", "infopower-nwj", (0, 1), offset=100.0)
    b = _fake_run(tmp_path, "dreamer", "dreamer", (0, 1, 2), offset=0.0)
    out = tmp_path / "plots" / "curves.png"
    drawn = plots.learning_curves([str(a), str(b)], str(out), y=["eval/return", "sim"])
    assert out.is_file() and out.stat().st_size > 1000
    assert sorted(drawn["eval/return"]) == ["dreamer", "infopower-nwj"]  # one line per variant
    c = drawn["eval/return"]["infopower-nwj"]
    np.testing.assert_array_equal(c["x"], [10_000, 497_000, 1_007_000])
    np.testing.assert_allclose(c["mean"], [115.0, 602.0, 1112.0])  # seeds differ by 10: mean +5, std 5
    np.testing.assert_allclose(c["hi"] - c["lo"], [10.0, 10.0, 10.0])
    assert list(drawn["sim"]["dreamer"]["n"]) == [3, 3, 3]
    # The sweep directory form finds both runs too.
    assert sorted(plots.learning_curves(str(tmp_path), None)["eval/return"]) == ["dreamer", "infopower-nwj"]

    md = tmp_path / "table.md"
    text = plots.table({"Dreamer": str(b), "InfoPower": str(a)}, ["Rew@500k", "Rew@1M", "Sim@1M"], str(md))
    assert md.read_text() == text
    # dreamer at 497k: 497 + {0, 10, 20} -> 507 ± 8.16; infopower-nwj: 597 + {0, 10} -> 602 ± 5.
    assert text.splitlines() == [
        "| Name | Rew@500k | Rew@1M | Sim@1M | Seeds |",
        "|:--|--:|--:|--:|--:|",
        "| Dreamer | 507 ± 8 | 1017 ± 8 | **0.60 ± 0.08** | 3 |",
        "| InfoPower | **602 ± 5** | **1112 ± 5** | 0.55 ± 0.05 | 2 |",
    ], text
    assert "–" in plots.table({"x": str(a)}, ["Rew@2M"])  # no record near 2M
    # A run stopped short of the column is shown with the step it reached, not as 1M.
    short = [{"seed": 0, "env_steps": st, "eval/return": 5.0} for st in range(7_000, 958_000, 10_000)]
    assert "5.00 ± 0.00 (at 957k)" in plots.table({"x": short}, ["Rew@1M"])
    for col in ("Rew@500k", "Rew@100k"):                   # 3k off: within one eval interval
      assert "(at" not in plots.table({"x": short}, [col])
    # Bold within groups of rows: each task's best, not the table's.
    grouped = plots.table([(("t1", "a"), [{"env_steps": 10, "eval/return": 1.0}]),
                           (("t1", "b"), [{"env_steps": 10, "eval/return": 2.0}]),
                           (("t2", "a"), [{"env_steps": 10, "eval/return": 0.5}]),
                           (("t2", "b"), [{"env_steps": 10, "eval/return": 0.1}])],
                          ["Rew@10"], row_header=["Task", "Name"], bold_within=0, note="a note")
    assert [l.count("**") for l in grouped.splitlines()[2:6]] == [0, 2, 2, 0]
    assert grouped.endswith("\na note\n")
    # Per-seed hyperparameters override the config's value for grouping.
    assert sorted(plots.group_records([{"level": 3, "hp/level": 1}, {"level": 3}], ("level",))) == ["1", "3"]
    with pytest.raises(ValueError, match="Rew@500k"):
        plots.table({"x": str(a)}, ["Rew500k"])

    text = plots.summary([str(a), str(b)])
    assert "infopower-nwj: 2 seed(s), 1,007,000 env steps" in text
    assert "eval/return   latest 1112.0 ± 5.0 (at 1,007,000), best 1112.0 ± 5.0" in text and "sim" in text


def test_plot_command_labels_sources_and_refuses_bad_input(tmp_path, capsys):
    from mjx_infopower import cli
    a = _fake_run(tmp_path, "plain", "infopower-nwj", (0, 1), offset=100.0)
    b = _fake_run(tmp_path, "option", "infopower-nwj", (0,), offset=0.0)   # same variant, other run
    out = tmp_path / "cmp.png"
    assert cli.main(["plot", str(a), str(b / "metrics.jsonl"), "--label", "plain", "--label", "option",
                     "--at", "500k", "--y", "eval/return", "--y", "sim", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert out.is_file() and out.stat().st_size > 1000
    # one line per label, not pooled by their shared variant: plain 597 + {0, 10}, option 497
    assert "plain: 2 seed(s), 1,007,000 env steps" in text and "option: 1 seed(s)" in text
    assert "| plain | **602 ± 5** | **0.55 ± 0.05** | 2 |" in text, text
    assert "| option | 497 ± 0 | 0.50 ± 0.00 | 1 |" in text, text
    # without labels they pool as one variant, also two metrics files of one folder (same run name)
    assert cli.main(["plot", str(a), str(b)]) == 0
    assert "infopower-nwj: 3 seed(s)" in capsys.readouterr().out
    for name in ("one.jsonl", "two.jsonl"):     # metrics files carry the variant (the loop writes it)
        recs = [json.loads(l) for l in (a / "metrics.jsonl").read_text().splitlines()]
        (tmp_path / name).write_text("".join(json.dumps({**r, "variant": "v"}) + "\n" for r in recs))
    assert cli.main(["plot", str(tmp_path / "one.jsonl"), str(tmp_path / "two.jsonl")]) == 0
    assert "v: 4 seed(s)" in capsys.readouterr().out
    for argv, msg in [([str(a), "--out", str(out)], "already exists"),
                      ([str(a), "--label", "x", "--label", "y"], "2 --label value(s) for 1 source(s)"),
                      ([str(tmp_path / "nope")], "no run directory or metrics file"),
                      ([str(a), "--y", "loss/none"], "no finite values"),
                      ([str(a), "--at", "5 steps"], "cannot read env steps"),
                      ([str(a), "--out", str(tmp_path / "x.jpg")], "must end in .png")]:
        assert cli.main(["plot"] + argv) == 2, argv
        assert msg in capsys.readouterr().err, argv
    before = out.stat().st_mtime_ns
    assert cli.main(["plot", str(a), "--out", str(out), "--overwrite"]) == 0
    assert out.stat().st_mtime_ns != before

def test_progress_plain_lines_and_tty():
    clock = iter([0.0, 10.0, 20.0, 30.0]).__next__
    out = io.StringIO()
    p = progress.Progress(10_000, stream=out, every_s=0.0, clock=clock)
    p.update(0, 0)
    p.update(1000, 50, {"train/return": 12.345})  # first interval: 100 fps, 5 upd/s
    line = p.update(3000, 150, {"eval/return": 300.0})  # second interval replaces it: 200 fps
    assert line == ("[ 30.0%] env 3,000/10,000 | 200.0 fps | 10.0 upd/s | train/return 12.3 "
                    "eval/return 300.0 | ETA 35s"), line
    assert out.getvalue().count("\n") == 3 and "\r" not in out.getvalue()

    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty = Tty()
    p = progress.Progress(100, stream=tty, clock=iter([0.0, 1.0, 2.0]).__next__, every_s=0.0)
    p.update(10)
    p.update(20)
    p.close()
    assert tty.getvalue().count("\r") == 2 and tty.getvalue().endswith("\n")
    assert progress.format_duration(3725) == "1h02m05s" and progress.format_duration(float("nan")) == "?"
