"""Atomic writes and safe loading (pipeline/io.py)."""
import os

import pytest
import torch

from pipeline import io


def test_an_atomic_write_replaces_the_file_with_a_plain_files_permissions(tmp_path):
    path = tmp_path / "sub" / "file.bin"
    io.write_bytes_atomic(path, b"first")
    io.write_bytes_atomic(path, b"second")
    assert path.read_bytes() == b"second" and os.listdir(path.parent) == ["file.bin"]
    assert path.stat().st_mode & 0o777 == 0o666 & ~io._UMASK


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path, monkeypatch):
    path = tmp_path / "file.json"
    io.write_json_atomic(path, {"a": 1})

    def fail(*args):
        raise OSError("disk full")

    monkeypatch.setattr(io.os, "replace", fail)
    with pytest.raises(OSError, match="disk full"):
        io.write_json_atomic(path, {"a": 2})
    assert path.read_text() == '{\n  "a": 1\n}' and os.listdir(tmp_path) == ["file.json"]


def test_safetensors_round_trip_and_one_line_errors(tmp_path):
    path = tmp_path / "model.safetensors"
    io.save_safetensors(path, {"w": torch.arange(6.0).reshape(2, 3)}, {"schema": "demo/1", "note": "x"})
    tensors, metadata = io.load_safetensors(path, "demo/1")
    assert torch.equal(tensors["w"], torch.arange(6.0).reshape(2, 3)) and metadata["note"] == "x"
    with pytest.raises(ValueError, match=r"model.safetensors has schema 'demo/1', expected 'other/1'$"):
        io.load_safetensors(path, "other/1")
    path.write_bytes(path.read_bytes()[:20])  # truncated
    with pytest.raises(ValueError, match=r"model.safetensors is not a readable safetensors file: ") as error:
        io.load_safetensors(path, "demo/1")
    assert "\n" not in str(error.value)


def test_a_run_dir_from_before_a_key_resumes_with_what_its_runs_had(tmp_path):
    from pipeline.runs import check_run_config

    (tmp_path / "config.yaml").write_text("seed: 1\nfeedback: {budget: 25}\nreward: {preference: {path: null}}\n")
    current = {"seed": 1, "feedback": {"budget": 25, "num_prior_pairs": 0, "prior_fraction": 0.5},
               "reward": {"preference": {"path": None, "output": "tanh"}}}
    check_run_config(tmp_path, current, resumable=())  # keys added since: their old behaviour, so it resumes
    current["feedback"]["num_prior_pairs"] = 200
    with pytest.raises(ValueError) as error:
        check_run_config(tmp_path, current, resumable=())
    assert "(feedback.num_prior_pairs: 0 on disk, 200 asked)" in str(error.value)
