"""benchmarks/bench_common.Store: resumable result cells that concurrent benchmark runs share."""

import json

import numpy as np
import pytest

from benchmarks.bench_common import Store, code_fingerprint


def test_cells_are_reused_only_with_equal_settings(tmp_path):
    path = tmp_path / "t.json"
    Store(path).put("CartPole-v1|nsac", {"seeds": 2}, {"return_mean": 1.0})
    store = Store(path)
    assert store.get("CartPole-v1|nsac", {"seeds": 2})["return_mean"] == 1.0
    assert store.get("CartPole-v1|nsac", {"seeds": 3}) is None
    assert store.get("Acrobot-v1|nsac", {"seeds": 2}) is None


def test_two_stores_on_one_file_keep_each_others_cells(tmp_path):
    path = tmp_path / "t.json"
    first, second = Store(path), Store(path)  # two benchmark processes opened the file
    first.put("a|nsac", {"seeds": 1}, {"return_mean": 1.0})
    second.put("b|ppo", {"seeds": 1}, {"return_mean": 2.0})
    second.meta(jax_version="x")
    first.put("c|dqn", {"seeds": 1}, {"return_mean": 3.0})
    on_disk = json.loads(path.read_text())
    assert set(on_disk["cells"]) == {"a|nsac", "b|ppo", "c|dqn"}
    assert on_disk["jax_version"] == "x"
    assert first.get("b|ppo", {"seeds": 1})["return_mean"] == 2.0  # a write refreshes the view


def test_find_returns_the_cell_with_equal_settings_whatever_its_key(tmp_path):
    store = Store(tmp_path / "r.json")
    store.put("baseline|HVAC-1Zone-v0|0", {"seeds": 10, "base_seed": 0}, {"return_mean": -1.0})
    store.put("baseline|HVAC-1Zone-v0|100", {"seeds": 10, "base_seed": 100}, {"return_mean": -2.0})
    key, cell = store.find({"seeds": 10, "base_seed": 100})
    assert key == "baseline|HVAC-1Zone-v0|100" and cell["return_mean"] == -2.0
    assert store.find({"seeds": 10, "base_seed": 1}) is None
    assert store.find({"seeds": 10}) is None  # a subset of the settings is not the same run


def test_trees_benchmark_reuses_the_table1_cell_of_the_same_run(tmp_path, monkeypatch):
    """benchmarks/trees.py takes a Table 1 cell with equal settings instead of training, and reports
    it against the published figures; a cell with other settings is not taken."""
    from benchmarks import trees
    from benchmarks.bench_common import cell_settings, make_config

    def no_training(*args, **kwargs):
        raise AssertionError("trained although table1.json holds the same run")

    monkeypatch.setattr(trees, "RESULTS", tmp_path)
    monkeypatch.setattr(trees, "run_cell", no_training)
    config = make_config("sympol", "Acrobot-v1", 1_000_000)
    record = {"algo": "sympol", "env": "Acrobot-v1", "seeds": 2, "env_steps_per_seed": 999_424, "return_mean": -82.0,
              "return_std": 1.0, "return_per_seed": [-81.0, -83.0], "nodes_mean": 60.5, "nodes_per_seed": [55, 66],
              "wall_seconds": 60.0}
    Store(tmp_path / "table1.json").put("Acrobot-v1|sympol", cell_settings(2, 1_000_000, 100, config), record)
    assert trees.main(["--envs", "Acrobot-v1", "--algos", "sympol", "--seeds", "2"]) == 0
    cell = json.loads((tmp_path / "trees.json").read_text())["cells"]["Acrobot-v1|sympol"]
    assert cell["reused_from"] == "table1.json|Acrobot-v1|sympol" and cell["return_mean"] == -82.0
    row = next(line for line in (tmp_path / "trees.md").read_text().splitlines() if line.startswith("| SYMPOL"))
    assert "| -80 | 78.6 | -2.00 | -18.1 |" in row and "| -83.00 |" in row  # published, differences, worst seed
    with pytest.raises(AssertionError, match="trained although"):  # a 3-seed run is not the 2-seed cell
        trees.main(["--envs", "Acrobot-v1", "--algos", "sympol", "--seeds", "3"])


def test_prune_batches_are_found_by_env_and_tag(tmp_path):
    from benchmarks.prune import batch_name, batch_stores

    for stem in (batch_name("HVAC-5Zone-v0"), batch_name("HVAC-5Zone-v0", "rbc_start"), "HVAC-5Zone-v0@a",
                 batch_name("HVAC-1Zone-v0", "rbc_start")):
        (tmp_path / f"{stem}.json").write_text("{}")
    assert batch_stores(tmp_path, "HVAC-5Zone-v0") == [
        ("", tmp_path / "HVAC-5Zone-v0.json"), ("a", tmp_path / "HVAC-5Zone-v0@a.json"),
        ("rbc_start", tmp_path / "HVAC-5Zone-v0@rbc_start.json")]
    assert batch_stores(tmp_path, "CartPole-v1") == []


def test_cells_of_other_code_are_rerun_unless_any_code(tmp_path):
    path = tmp_path / "t.json"
    Store(path).put("a|nsac", {"seeds": 1}, {"return_mean": 1.0})
    data = json.loads(path.read_text())
    data["cells"]["b|nsac"] = {"return_mean": 2.0, "settings": {"seeds": 1}}  # stored before fingerprints
    data["cells"]["c|nsac"] = {"return_mean": 3.0, "settings": {"seeds": 1}, "code": "0" * 16}  # other code
    path.write_text(json.dumps(data))
    store = Store(path)
    assert data["cells"]["a|nsac"]["code"] == store.code
    assert store.get("a|nsac", {"seeds": 1})["return_mean"] == 1.0
    assert store.get("b|nsac", {"seeds": 1}) is None and store.get("c|nsac", {"seeds": 1}) is None
    assert store.find({"seeds": 1})[0] == "a|nsac"
    anyway = Store(path, any_code=True)
    assert anyway.get("b|nsac", {"seeds": 1})["return_mean"] == 2.0
    assert anyway.get("c|nsac", {"seeds": 1})["return_mean"] == 3.0


def test_a_reused_cell_keeps_its_producers_code(tmp_path):
    source = Store(tmp_path / "r.json", any_code=True)
    source.put("x", {"seeds": 1}, {"return_mean": 1.0, "code": "f" * 16})
    record = source.reusable({"seeds": 1})
    Store(tmp_path / "t.json").put("y", {"seeds": 2}, record)
    cell = json.loads((tmp_path / "t.json").read_text())["cells"]["y"]
    assert cell["code"] == "f" * 16 and cell["reused_from"] == "r.json|x"


def test_code_fingerprint_ignores_prose_and_sees_code(tmp_path):
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    module = pkg / "m.py"
    module.write_text('"""Doc."""\n\ndef f(x):\n    """Twice x."""\n    return 2 * x  # double\n')
    before = code_fingerprint((pkg,))
    module.write_text('"""Other doc."""\n\n\ndef f(x):\n    # a comment\n    """Two times x."""\n    return 2 * x\n')
    assert code_fingerprint((pkg,)) == before
    module.write_text('"""Doc."""\n\ndef f(x):\n    """Twice x."""\n    return 3 * x\n')
    assert code_fingerprint((pkg,)) != before
    module.write_text('"""Doc."""\n\ndef f(x):\n    """Twice x."""\n    return 2 * x\n')
    (pkg / "n.py").write_text("y = 1\n")
    assert code_fingerprint((pkg,)) != before  # a new module is new code


def test_pareto_counts_robustness_batches_and_sets_controller_started_ones_apart(tmp_path, monkeypatch):
    """interpretability.py takes every robustness.py batch of an env as a point; the smallest policy
    meeting the return is one started from a controller's file only when those are allowed."""
    from benchmarks import interpretability

    monkeypatch.setattr(interpretability, "RESULTS", tmp_path)
    store = Store(tmp_path / "robustness.json")
    for key, parameters, ret, start in (("baseline|HVAC-1Zone-v0|0", 470.0, -3470.0, ""),
                                        ("rbc_start_k4@35040|HVAC-1Zone-v0|0", 88.0, -3157.0, "rbc.json"),
                                        ("baseline|CartPole-v1|0", 60.0, 500.0, "")):
        store.put(key, {"config": {"init_policy": start}}, {"parameters_mean": parameters, "return_mean": ret, "seeds": 10})
    store.put("controllers|HVAC-1Zone-v0|0", {"seeds": 10}, {"rule_based": [-3157.0] * 10})
    points = interpretability.batch_points("HVAC-1Zone-v0")
    assert [p["family"] for p in points] == ["batch baseline (seeds 0-9)", "batch rbc_start_k4@35040 (seeds 0-9)"]
    assert "started_from" not in points[0] and points[1]["started_from"] == "rbc.json"
    summary = interpretability.pareto_summary("HVAC-1Zone-v0", points, -3471.6)
    learned = interpretability.pareto_summary("HVAC-1Zone-v0", points, -3471.6, learned_only=True)
    assert summary["smallest_meeting_return"]["parameters"] == 88.0
    assert learned["smallest_meeting_return"]["parameters"] == 470.0


def test_pareto_claims_a_return_target_only_on_ten_seeds():
    """A 4-seed screen above the target is a point of the picture, not the smallest policy meeting it."""
    from benchmarks import interpretability

    points = [{"family": "shared K=2 C=3", "parameters": 7.0, "return": 499.0, "seeds": 4},
              {"family": "pruned", "parameters": 13.0, "return": 499.5, "seeds": 10},
              {"family": "SYMPOL (published, nodes)", "parameters": 5.0, "return": 500.0, "seeds": None, "reference": True}]
    summary = interpretability.pareto_summary("CartPole-v1", points, 495.0)
    assert summary["smallest_meeting_return"]["family"] == "pruned"
    assert summary["best_return_within_size"]["family"] == "pruned"


def test_interpretability_reads_the_preset_batches_by_default_and_refuses_bad_extra_in_one_line(tmp_path, capsys):
    """The folders the committed rules/ files come from are the defaults and hold policy files; ``--extra``
    replaces one of them and ``--no-default-extra`` drops them; a malformed or missing ``--extra`` exits
    with status 2 and one line before anything is read or written."""
    from benchmarks import interpretability
    from benchmarks.bench_common import REPOSITORY

    parser = interpretability.build_parser()
    defaults = interpretability.run_folders(parser, parser.parse_args([]))
    assert defaults == {env: REPOSITORY / folder for env, folder in interpretability.DEFAULT_EXTRA.items()}
    assert all(list(folder.glob("policy_seed*.json")) for folder in defaults.values())
    replaced = interpretability.run_folders(parser, parser.parse_args(["--extra", f"MountainCar-v0={tmp_path}"]))
    assert replaced["MountainCar-v0"] == tmp_path.resolve() and replaced["Blackjack-v1"] == defaults["Blackjack-v1"]
    assert interpretability.run_folders(parser, parser.parse_args(["--no-default-extra"])) == {}
    out = tmp_path / "rules"
    for bad in (["--extra", "MountainCar-v0"], ["--extra", "MountainCar-v0=/no/such/folder"],
                ["--extra", f"Mountaincar-v0={tmp_path}"], ["--visited", "-1"]):
        with pytest.raises(SystemExit) as exit_info:
            interpretability.main(bad + ["--out", str(out)])
        assert exit_info.value.code == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "error:" in err, err
    assert not out.exists()


def test_real_policy_folders_are_resumable_by_file_content(tmp_path, monkeypatch):
    """benchmarks/hvac.py --real-policies: one real year per policy file, stored after each, and a
    rerun runs only the files whose content changed (the EnergyPlus year is faked here)."""
    from benchmarks import hvac

    calls = []

    def fake_year(path):
        calls.append(path.name)
        return -float(len(path.read_text()))

    monkeypatch.setattr(hvac, "real_policy_return", fake_year)
    folder = tmp_path / "batch"
    folder.mkdir()
    for seed, text in enumerate(["a" * 7000, "b" * 7500, "c" * 7300]):
        (folder / f"policy_seed{seed}.json").write_text(text)
    out = tmp_path / "hvac.json"
    out.write_text(json.dumps({"real": {"constant": [-9000.0, -7274.1], "rule_based": -5479.4}}))
    hvac.evaluate_policy_folders(out, [folder])
    assert calls == ["policy_seed0.json", "policy_seed1.json", "policy_seed2.json"]
    entry = json.loads(out.read_text())["real"]["policy_folders"][str(folder)]
    assert entry["return_mean"] == pytest.approx(-7266.666666, rel=1e-9)
    assert (entry["return_worst"], entry["return_best"], entry["policies"]) == (-7500.0, -7000.0, 3)
    assert entry["best_constant"] == -7274.1 and entry["rule_based"] == -5479.4
    assert entry["every_policy_beats_best_constant"] is False
    hvac.evaluate_policy_folders(out, [folder])
    assert len(calls) == 3  # nothing changed: nothing runs again
    (folder / "policy_seed1.json").write_text("d" * 7100)
    (folder / "policy_seed2.json").write_text("e" * 7200)
    hvac.evaluate_policy_folders(out, [folder])
    assert calls[3:] == ["policy_seed1.json", "policy_seed2.json"]
    entry = json.loads(out.read_text())["real"]["policy_folders"][str(folder)]
    assert entry["return_worst"] == -7200.0 and entry["every_policy_beats_best_constant"] is True


def _tiny_cell(store, checkpoints):
    from benchmarks.bench_common import make_config, run_cell

    config = make_config("nsac", "CartPole-v1", 2048, num_rules=3, max_conditions=2, num_envs=4, rollout_steps=32)
    return run_cell("nsac", config, 2, 2, lambda m: None, checkpoints=checkpoints)


@pytest.mark.slow
def test_an_interrupted_cell_resumes_to_the_uninterrupted_record(tmp_path, monkeypatch):
    """run_cell(checkpoints=...) checkpoints during training, resumes an interrupted cell from its newest
    valid checkpoint to the very record an uninterrupted run gives, and removes its checkpoints."""
    from benchmarks import bench_common

    store = Store(tmp_path / "t.json")
    folder = store.checkpoint_dir("CartPole-v1|nsac", {"seeds": 2})
    assert folder.parent == tmp_path / "checkpoints"
    assert folder != store.checkpoint_dir("CartPole-v1|nsac", {"seeds": 3})
    full = _tiny_cell(store, folder)
    assert not folder.exists()  # done: its checkpoints are gone
    assert "resumed_from_update" not in full
    monkeypatch.setattr(bench_common.shutil, "rmtree", lambda *a, **k: None)  # keep them, as a killed run does
    _tiny_cell(store, folder)
    saved = sorted((folder / "checkpoints").glob("ckpt_*.json"))
    assert len(saved) == 2  # the newest two
    saved[-1].with_suffix(".msgpack").unlink()  # the run "died" before its last chunk
    saved[-1].unlink()
    resumed = _tiny_cell(store, folder)
    assert resumed["resumed_from_update"] == json.loads(saved[0].read_text())["update"] > 0
    for field in ("return_per_seed", "parameters_per_seed", "env_steps_per_seed"):
        assert resumed[field] == full[field]


def test_a_stopped_cell_exits_with_one_line(tmp_path, monkeypatch, capsys):
    from benchmarks import bench_common
    from nsac_jax.running.runner import TrainingStopped

    def stopped(*args, **kwargs):
        raise TrainingStopped("SIGINT: stopped at update 3/16, checkpoint saved; resume with: nsac train --resume X", 130)

    monkeypatch.setattr(bench_common, "run_training", stopped)
    with pytest.raises(SystemExit) as exit_info:
        _tiny_cell(Store(tmp_path / "t.json"), tmp_path / "ck")
    assert exit_info.value.code == 130
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "stopped at update 3/16" in err and "rerun the same command" in err
    assert "nsac train --resume" not in err


@pytest.mark.slow
def test_the_real_energyplus_row_trains_each_seed_once_with_its_twins_settings(tmp_path, capsys):
    """benchmarks/hvac_real.py, run on a surrogate in place of EnergyPlus: one stored cell per seed with the
    twin's settings (workers as num_envs, NSAC unstaggered), the report, and a rerun that trains nothing."""
    from benchmarks import hvac_real

    tiny = tmp_path / "tiny.toml"
    tiny.write_text("num_rules = 2\nmax_conditions = 2\nrollout_steps = 32\n")
    argv = ["--env", "HVAC-1Zone-v0", "--twin", "HVAC-1Zone-v0", "--algos", "nsac", "--seeds", "2", "--years", "0.01",
            "--workers", "2", "--config-nsac", str(tiny), "--out", str(tmp_path / "real.json")]
    assert hvac_real.main(argv) == 0
    cells = json.loads((tmp_path / "real.json").read_text())["cells"]
    assert sorted(cells) == ["nsac|seed0", "nsac|seed1"]
    config = cells["nsac|seed0"]["config"]
    assert (config["env"], config["num_envs"], config["stagger_envs"], config["normalize_critic_obs"]) == \
        ("HVAC-1Zone-v0", 2, False, True)  # the twin's preset normalises the critic's inputs
    assert config["total_steps"] == round(0.01 * 365 * 96) and config["num_rules"] == 2
    assert cells["nsac|seed0"]["return_per_seed"] != cells["nsac|seed1"]["return_per_seed"]
    assert (tmp_path / "real" / "nsac" / "seed1" / "policy_seed0.json").exists()
    report = (tmp_path / "real.md").read_text()
    assert "| nsac | `HVAC-1Zone-v0` | HVAC-1Zone-v0 | 2 | 0.01 | 2 |" in report
    capsys.readouterr()
    assert hvac_real.main(argv) == 0
    assert capsys.readouterr().out.count("done already, skipped") == 2
    bad = tmp_path / "bad.toml"
    bad.write_text("num_rules = [")
    with pytest.raises(SystemExit) as exit_info:
        hvac_real.main([*argv[:-4], "--config-nsac", str(bad)])
    lines = capsys.readouterr().err.strip().splitlines()
    assert exit_info.value.code == 2 and len(lines) == 1 and "--config-nsac" in lines[0] and "not valid TOML" in lines[0]


def test_table1_reports_the_real_energyplus_runs_beside_the_controllers(tmp_path):
    """table1.py's real-EnergyPlus section: one row per learner and start from hvac_real.py's stores, its
    seeds' mean, std, worst and count above the best constant, then the controllers' years."""
    from benchmarks import table1

    (tmp_path / "hvac.json").write_text(json.dumps({"real": {"rule_based": -5000.0, "constant": [-9000.0, -7000.0]}}))
    # PPO's second seed is the best constant's own year, stored rounded to 0.1: equal, not above
    years = {"nsac": [-7500.0, -6500.0, -6000.0], "ppo": [-6900.0, -6999.96, -6800.0]}
    for name, algos in (("hvac_real.json", ("nsac", "ppo")), ("hvac_real_rbc_anchor.json", ("nsac",))):
        store = Store(tmp_path / name)
        for algo in algos:
            for seed, year in enumerate(years[algo] if name == "hvac_real.json" else [-5000.0] * 3):
                record = {"algo": algo, "env": "sinergym:Eplus-5zone-hot-discrete-v1", "return_per_seed": [year],
                          "wall_seconds": 600.0, "config": {"total_steps": 35_040 * 10, "num_envs": 4}}
                store.put(f"{algo}|seed{seed}", {"seed": seed, "twin": "HVAC-1Zone-v0"}, record)
    lines = table1.real_energyplus_lines(tmp_path)
    rows = [line for line in lines if line.startswith("| ") and not line.startswith("| learner")]
    assert len(rows) == 5
    nsac, ppo, anchored, rbc, constant = rows
    mean, std = np.mean(years["nsac"]), np.std(years["nsac"])
    assert nsac.startswith("| NSAC | no rules") and f"| {mean:,.1f} ± {std:,.1f} | -7,500.0 | 2 / 3 | 10.0 min |" in nsac
    assert ppo.startswith("| PPO | no rules") and "| 2 / 3 (1 equal) |" in ppo and "| 10.00 | 4 |" in ppo
    assert anchored.startswith("| NSAC | the imitated RBC") and "| -5,000.0 ± 0.0 | -5,000.0 | 3 / 3 |" in anchored
    assert "| -5,000.0 |" in rbc and rbc.startswith("| rule-based") and "| -7,000.0 |" in constant
    assert table1.real_energyplus_lines(tmp_path / "nothing") == []


def test_robustness_refuses_a_variant_that_does_not_validate_before_training(tmp_path, monkeypatch, capsys):
    """robustness.py with a variant that validates on its first env and not on its second (rbc_start's
    init_policy exists for HVAC-1Zone-v0, not for CartPole-v1): exit 2 with one line naming the
    variant and the env, before any cell trains and with nothing written."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    monkeypatch.syspath_prepend(str(root / "benchmarks"))  # the script imports bench_common as a top-level module
    import robustness

    def no_training(*args, **kwargs):
        raise AssertionError("a cell trained before every config was checked")

    monkeypatch.setattr(robustness, "run_cell", no_training)
    monkeypatch.setattr(robustness, "RESULTS", tmp_path)
    monkeypatch.chdir(root)  # init_policy paths are relative to the repository root
    code = robustness.main(["--envs", "HVAC-1Zone-v0", "CartPole-v1", "--batches", "0", "--variant", "rbc_start",
                            "--total-steps", "1024"])
    assert code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "variant 'rbc_start' on CartPole-v1: init_policy" in lines[0]
    assert list(tmp_path.iterdir()) == []


def test_table1_writes_a_trained_cells_files_only_with_policies(tmp_path, monkeypatch):
    """--policies DIR hands run_cell the folder DIR/<row>_<algo> (a row's '/' as '_'), created; without
    it no folder is written."""
    from benchmarks import table1

    folders = []

    def fake_cell(algo, config, seeds, episodes, log, exact_blackjack=False, base_seed=0, out=None, checkpoints=None):
        folders.append(out)
        return {"algo": algo, "env": config.env, "seeds": seeds, "return_mean": 1.0, "return_std": 0.0,
                "return_per_seed": [1.0] * seeds, "wall_seconds": 1.0, "train_seconds": 1.0}

    monkeypatch.setattr(table1, "run_cell", fake_cell)
    monkeypatch.setattr(table1, "optimal_values", lambda store, env_ids: {})
    monkeypatch.setattr(table1, "markdown", lambda *args: "")
    argv = ["--envs", "Postman-Fixed-v0/masked", "--algos", "qtable", "--seeds", "2", "--out", str(tmp_path / "a")]
    assert table1.main(argv + ["--policies", str(tmp_path / "p")]) == 0
    assert folders == [tmp_path / "p" / "Postman-Fixed-v0_masked_qtable"] and folders[0].is_dir()
    argv[-1] = str(tmp_path / "b")
    assert table1.main(argv) == 0 and folders[1] is None
