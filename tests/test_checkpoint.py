"""Checkpoints: exact resume, corrupt checkpoints skipped, SIGINT writes one and exits."""

import csv
import io
import json
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from nsac_jax.cli import main

ARGS = ["--env", "CartPole-v1", "--seeds", "2", "--total-steps", "4096", "--rules", "3", "--max-conditions", "2",
        "--num-envs", "4", "--rollout-steps", "32", "--eval-episodes", "2", "--checkpoint-every", "8"]


def files_of(folder):
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.name.startswith("policy_seed") or p.name == "curves.csv"}


def resumable_copy(run, tmp_path, keep: int):
    """A copy of the finished ``run`` folder with only its ``keep`` oldest checkpoints and without
    its policy files and curves, which a resume must write again. -> the copy's path."""
    copy = tmp_path / "copy"
    shutil.copytree(run, copy)
    manifests = sorted((copy / "checkpoints").glob("ckpt_*.json"), key=lambda p: json.loads(p.read_text())["update"])
    for manifest in manifests[keep:]:
        manifest.with_suffix(".msgpack").unlink()
        manifest.unlink()
    for p in [*copy.glob("policy_seed*.json"), copy / "curves.csv"]:
        p.unlink()
    return copy


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("full") / "run"
    assert main(["train", *ARGS, "--out", str(out)]) == 0
    return out


def test_resume_from_older_checkpoint_is_bit_identical(full_run, tmp_path):
    assert len(list((full_run / "checkpoints").glob("ckpt_*.json"))) == 2
    copy = resumable_copy(full_run, tmp_path, keep=1)
    assert main(["train", "--resume", str(copy)]) == 0
    assert files_of(copy) == files_of(full_run)


def test_corrupt_newest_checkpoint_falls_back_to_previous(full_run, tmp_path, capsys):
    copy = tmp_path / "copy"
    shutil.copytree(full_run, copy)
    newest = sorted((copy / "checkpoints").glob("ckpt_*.msgpack"))[-1]
    data = bytearray(newest.read_bytes())
    data[len(data) // 2] ^= 0xFF
    newest.write_bytes(bytes(data))
    assert main(["train", "--resume", str(copy)]) == 0
    assert "checksum mismatch" in capsys.readouterr().err
    assert files_of(copy) == files_of(full_run)


def test_resume_refuses_a_different_config(full_run):
    assert main(["train", "--resume", str(full_run), "--rules", "5"]) == 2


def test_resume_refuses_a_checkpoint_of_another_state_layout_with_one_line(full_run, tmp_path, capsys, monkeypatch):
    """A checkpoint whose state lacks a field of this version's (flax's restore raises ValueError)
    is refused with one line naming the checkpoint, not a traceback."""
    from nsac_jax.running import checkpoint

    def missing_field(template, data):
        raise ValueError("Missing field plateau in state dict while restoring an instance of TreeState")

    copy = tmp_path / "copy"
    shutil.copytree(full_run, copy)
    monkeypatch.setattr(checkpoint, "restore", missing_field)
    capsys.readouterr()
    assert main(["train", "--resume", str(copy)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("--resume: the checkpoint at update ") and "Missing field plateau" in err[0]


@pytest.mark.slow  # end-to-end: the group .ci/run runs with -m slow
def test_sigint_checkpoints_and_resume_matches_uninterrupted(tmp_path):
    long_args = [a if a != "4096" else "400000" for a in ARGS]
    long_args[long_args.index("--checkpoint-every") + 1] = "0"
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "nsac_jax", "train", *long_args, "--out", str(out)],
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 240
        for line in proc.stderr:
            if line.startswith("update"):
                break
            assert time.time() < deadline
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "--resume" in err and "Traceback" not in err
    manifest = sorted((out / "checkpoints").glob("ckpt_*.json"))[-1]
    assert json.loads(manifest.read_text())["update"] > 0


@pytest.mark.slow  # ~95 s: the group .ci/run runs with -m slow
@pytest.mark.parametrize("algo", ["rainbow", "sac"])
def test_replay_learners_checkpoint_and_resume_bit_identically(algo, tmp_path):
    """Rainbow's and SAC's states hold flashbax buffer states (not flax structs), which msgpack
    refused before every dataclass node was registered with flax's serialization."""
    args = ["--algo", algo, "--env", "CartPole-v1", "--seeds", "2", "--total-steps", "2048", "--num-envs", "4",
            "--eval-episodes", "2", "--checkpoint-every", "4"]
    full = tmp_path / "full"
    assert main(["train", *args, "--out", str(full)]) == 0
    assert len(list((full / "checkpoints").glob("ckpt_*.json"))) == 2
    copy = resumable_copy(full, tmp_path, keep=1)
    assert main(["train", "--resume", str(copy)]) == 0
    assert (copy / "curves.csv").read_bytes() == (full / "curves.csv").read_bytes()


@pytest.mark.slow  # several compilations, one per buffer stage: the group .ci/run runs with -m slow
def test_sympol_resumes_bit_identically_from_a_checkpoint_before_its_rollouts_grow(tmp_path, capsys):
    """SYMPOL's dynamic buffer runs one compiled phase per rollout length; a run resumed from a
    checkpoint in the first phase goes through the later, longer-rollout phases (whose growing
    batch and plateau schedule read the restored update and env-step counters) exactly as the
    uninterrupted run."""
    config = tmp_path / "sympol.toml"
    config.write_text("depth = 2\nbuffer_stages = 3\nminibatch_size = 32\nnum_epochs = 1\neval_every = 512\n"
                      "plateau_episodes = 2\n")
    args = ["--algo", "sympol", "--env", "CartPole-v1", "--seeds", "2", "--total-steps", "6144", "--num-envs", "2",
            "--rollout-steps", "32", "--eval-episodes", "2", "--checkpoint-every", "28", "--config", str(config)]
    full = tmp_path / "full"
    assert main(["train", *args, "--out", str(full)]) == 0
    checkpoints = sorted((full / "checkpoints").glob("ckpt_*.json"), key=lambda p: json.loads(p.read_text())["update"])
    # 32 updates of 64 env steps fill the first of three equal shares, then 16 of 128 and 8 of 256
    assert [json.loads(p.read_text())["update"] for p in checkpoints] == [28, 56]
    copy = resumable_copy(full, tmp_path, keep=1)  # resume from update 28, in the first phase
    capsys.readouterr()
    assert main(["train", "--resume", str(copy)]) == 0
    assert "resumed from checkpoint at update 28" in capsys.readouterr().err  # not a run from scratch
    assert files_of(copy) == files_of(full)
    steps = [int(r.split(",")[2]) for r in (full / "curves.csv").read_text().splitlines()[1:] if r.startswith("0,")]
    assert sorted(set(np.diff([0, *steps]))) == [64, 128, 256]  # the run went through all three phases


@pytest.mark.slow  # a second training run and its resume: the group .ci/run runs with -m slow
def test_resume_keeps_the_search_every_schedule(tmp_path):
    """A resumed run's chunks take their first update index from the checkpoint, so a run with
    ``search_every = 3`` resumes to the same files; a schedule restarted at 0 would search on
    other updates (checked to fail with the resumed chunks' indices counted from 0)."""
    config = tmp_path / "search_every.toml"
    config.write_text("search_every = 3\nmax_kl = 0.0\n")   # unbounded: most replacements tried are kept
    out = tmp_path / "run"
    assert main(["train", *ARGS, "--config", str(config), "--out", str(out)]) == 0
    rows = list(csv.DictReader(io.StringIO((out / "curves.csv").read_text())))
    checkpointed = min(json.loads(p.read_text())["update"] for p in (out / "checkpoints").glob("ckpt_*.json"))
    assert any(int(r["update"]) > checkpointed and r["replacement_accepted"] == "1" for r in rows)   # what a shift would move
    copy = resumable_copy(out, tmp_path, keep=1)
    assert main(["train", "--resume", str(copy)]) == 0
    assert files_of(copy) == files_of(out)
