"""The Figure 3 script's input checks (benchmarks/hvac_figure3.py): refusals before anything runs."""

import json
import shutil
import sys
from pathlib import Path

import pytest

from benchmarks import hvac_figure3

RBC = Path(__file__).resolve().parents[1] / "benchmarks/results/hvac_policies/HVAC-1Zone-v0_rbc.json"


def run(monkeypatch, capsys, *argv):
    monkeypatch.setattr(sys, "argv", ["hvac_figure3.py", *map(str, argv)])
    with pytest.raises(SystemExit) as stopped:
        hvac_figure3.main()
    return stopped.value.code, capsys.readouterr().err.strip().splitlines()[-1]


def test_policies_that_would_write_the_same_plots_are_refused_before_anything_runs(tmp_path, monkeypatch, capsys):
    for folder in ("a", "b"):
        (tmp_path / folder).mkdir()
        shutil.copy(RBC, tmp_path / folder / "policy_seed0.json")
    out = tmp_path / "out"
    code, err = run(monkeypatch, capsys, "--env", "HVAC-1Zone-v0", "--out", out, "--policies",
                    tmp_path / "a/policy_seed0.json", tmp_path / "b/policy_seed0.json")
    assert code == 2 and "would both be plotted as" in err and "policy_seed0_winter.png" in err
    assert not out.exists()
    # the same file under another env is another policy run: its plots would collide with the recorded ones
    out.mkdir()
    (out / "figure3.json").write_text(json.dumps({f"HVAC-5Zone-v0:{tmp_path / 'a/policy_seed0.json'}": {}}))
    code, err = run(monkeypatch, capsys, "--env", "HVAC-1Zone-v0", "--out", out, "--policies",
                    tmp_path / "a/policy_seed0.json")
    assert code == 2 and err.startswith("hvac_figure3.py: error: --policies: HVAC-1Zone-v0:")


def test_an_unknown_env_or_an_unreadable_policy_is_refused_in_one_line(tmp_path, monkeypatch, capsys):
    code, err = run(monkeypatch, capsys, "--env", "HVAC-9Zone-v0", "--out", tmp_path, "--policies", RBC)
    assert code == 2 and err.startswith("hvac_figure3.py: error: --env: ")
    (tmp_path / "bad.json").write_text("{not json")
    code, err = run(monkeypatch, capsys, "--env", "HVAC-1Zone-v0", "--out", tmp_path, "--policies", RBC,
                    tmp_path / "bad.json")
    assert code == 2 and err.startswith(f"hvac_figure3.py: error: --policies: {tmp_path / 'bad.json'}: ")
    assert not (tmp_path / "figure3.json").exists()  # the good policy before it did not run either
