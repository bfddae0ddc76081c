"""The Figure 3 script's input checks (benchmarks/hvac_figure3.py): refusals before anything runs,
and reruns of recorded policies skipped."""

import json
import shutil
import sys
from pathlib import Path

from benchmarks import hvac_figure3

RBC = Path(__file__).resolve().parents[1] / "benchmarks/results/hvac_policies/HVAC-1Zone-v0_rbc.json"


def run(monkeypatch, capsys, *argv):
    """main() with ``argv``: (exit status, the last stderr line) when it exits, (None, None) when it returns."""
    monkeypatch.setattr(sys, "argv", ["hvac_figure3.py", *map(str, argv)])
    try:
        hvac_figure3.main()
    except SystemExit as stopped:
        return stopped.code, capsys.readouterr().err.strip().splitlines()[-1]
    return None, None


def test_policies_that_would_write_the_same_plots_are_refused_before_anything_runs(tmp_path, monkeypatch, capsys):
    for folder in ("a", "b"):
        (tmp_path / folder).mkdir()
        shutil.copy(RBC, tmp_path / folder / "policy_seed0.json")
    a, b = (tmp_path / f"{folder}/policy_seed0.json" for folder in ("a", "b"))
    out = tmp_path / "out"
    code, err = run(monkeypatch, capsys, "--env", "HVAC-1Zone-v0", "--out", out, "--policies", a, b)
    assert code == 2 and err == (f"hvac_figure3.py: error: --policies: HVAC-1Zone-v0:{b.resolve()} would overwrite the "
                                 f"plots of HVAC-1Zone-v0:{a.resolve()} ({out / 'policy_seed0'}_winter.png); give one "
                                 "a file name of its own")
    assert not out.exists()
    # the same file recorded under another env: its plots would be overwritten too
    out.mkdir()
    recorded = json.dumps({f"HVAC-5Zone-v0:{a.resolve()}": {}})
    (out / "figure3.json").write_text(recorded)
    code, err = run(monkeypatch, capsys, "--env", "HVAC-1Zone-v0", "--out", out, "--policies", a)
    assert code == 2 and f"would overwrite the plots of HVAC-5Zone-v0:{a.resolve()}" in err
    assert (out / "figure3.json").read_text() == recorded and not list(out.glob("*.png"))


def test_a_recorded_policy_is_skipped_however_its_path_is_written(tmp_path, monkeypatch, capsys):
    (tmp_path / "out").mkdir()
    shutil.copy(RBC, tmp_path / "policy_seed0.json")
    recorded = json.dumps({f"HVAC-1Zone-v0:{(tmp_path / 'policy_seed0.json').resolve()}": {"yearly_return": 1.0}})
    (tmp_path / "out/figure3.json").write_text(recorded)
    monkeypatch.chdir(tmp_path)
    assert run(monkeypatch, capsys, "--env", "HVAC-1Zone-v0", "--out", "out", "--policies", "policy_seed0.json",
               tmp_path / "policy_seed0.json", "./policy_seed0.json") == (None, None)
    assert (tmp_path / "out/figure3.json").read_text() == recorded and not list((tmp_path / "out").glob("*.png"))


def test_a_bad_env_or_policy_is_refused_in_one_line(tmp_path, monkeypatch, capsys):
    code, err = run(monkeypatch, capsys, "--env", "HVAC-9Zone-v0", "--out", tmp_path, "--policies", RBC)
    assert code == 2 and err.startswith("hvac_figure3.py: error: --env: ")
    (tmp_path / "bad.json").write_text("{not json")
    code, err = run(monkeypatch, capsys, "--env", "HVAC-1Zone-v0", "--out", tmp_path, "--policies", RBC,
                    tmp_path / "bad.json")
    assert code == 2 and err.startswith(f"hvac_figure3.py: error: --policies: {tmp_path / 'bad.json'}: policy: ")
    code, err = run(monkeypatch, capsys, "--env", "HVAC-5Zone-v0", "--out", tmp_path, "--policies", RBC)
    assert code == 2 and err.startswith(f"hvac_figure3.py: error: --policies: {RBC}: --policy: the policy is for ")
    assert not (tmp_path / "figure3.json").exists()  # the good policy before the bad one did not run either
