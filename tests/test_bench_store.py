"""benchmarks/bench_common.Store: resumable result cells that concurrent benchmark runs share."""

import json

from benchmarks.bench_common import Store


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
