"""scripts/kl_share.py: the share of a run's iterations whose KL sat above its free nats."""
import gzip
import json

import pytest

from tests import script_module

kl_share = script_module.load("kl_share")


def test_share_counts_iterations_above_the_free_nats_per_window(tmp_path, capsys):
  rows = [{"seed": 0, "env_steps": s, "variant": "infopower-nwj", "loss/kl": kl}
          for s, kl in ((8000, 0.9), (9000, 1.2), (25000, 1.1), (26000, 1.3), (27000, 0.5))]
  rows += [{"seed": 0, "env_steps": 27000, "eval/return": 300.0, "sim": None},
           {"seed": 1, "env_steps": 27000, "eval/return": 100.0, "sim": None}]
  rows.append({"seed": 0, "env_steps": 28000, "loss/kl": 0.8, "loss/kl_above_free_nats": 0.25})
  got = kl_share.share(rows, 1.0, [0, 20000, 50000, 80000])
  assert [(lo, hi) for lo, hi, *_ in got] == [(0, 20000), (20000, 50000), (50000, 80000)]
  assert got[0][2:] == (1.05, 0.5, None)
  lo, hi, kl, above, per_update = got[1]
  assert abs(kl - 0.925) < 1e-9 and above == 0.5 and per_update == 0.25
  assert got[2][2] != got[2][2] and got[2][4] is None     # an empty window: NaN, in its column
  assert kl_share.last_eval(rows) == (27000, 200.0)
  path = tmp_path / "run_metrics.jsonl.gz"
  with gzip.open(path, "wt") as f:
    f.write("\n".join(json.dumps(r) for r in rows) + "\n")
  kl_share.main([str(path), "--windows", "0,20000,50000"])
  out = capsys.readouterr().out
  assert "| run | infopower-nwj | 200 at 27k | 1.050 / 0.50 | 0.925 / 0.50 (0.25 of updates) |" in out
  kl_share.main([str(path), "--windows", "10000,20000,50000"])   # nothing in the first window
  assert "| run | infopower-nwj | 200 at 27k | - | 0.925 / 0.50 (0.25 of updates) |" in capsys.readouterr().out


def test_bad_input_is_a_usage_error_naming_it(tmp_path, capsys):
  path = tmp_path / "metrics.jsonl"
  path.write_text(json.dumps({"seed": 0, "env_steps": 1000, "variant": "mystery", "loss/kl": 1.2}) + "\n")
  for argv, message in (([str(tmp_path / "none.jsonl")], "no metrics file"),
                        ([str(path)], "variant 'mystery' is not one of")):
    with pytest.raises(SystemExit):
      kl_share.main(argv)
    assert message in capsys.readouterr().err
  kl_share.main([str(path), "--free-nats", "1"])          # told the free nats, it reads the run
  assert "| 1.200 / 1.00 |" in capsys.readouterr().out
