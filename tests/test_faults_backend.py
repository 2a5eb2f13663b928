"""`bklva eval --backend ...` bad input: one clear line, exit 2, nothing written, no Ray left running."""

from __future__ import annotations

import importlib.util
import socket

import pytest

from fault_harness import Sandbox

BASE = ("eval", "--tasks", "cup-pick-place", "--methods", "bklva", "--seeds", "1", "--no-progress", "--no-render",
        "--out", "ev")

CASES = [
    ("address-without-ray", ("--ray-address", "127.0.0.1:6379"), "--ray-address needs --backend ray"),
    ("shared-out-without-ray", ("--ray-shared-out",), "--ray-shared-out needs --backend ray"),
    ("unknown-backend", ("--backend", "dask"), "invalid choice: 'dask'"),
    ("rate-zero", ("--model-rate", "0"), "--model-rate must be a finite number of requests per minute above 0"),
    ("rate-nan", ("--model-rate", "nan"), "--model-rate must be"),
    ("attempts-zero", ("--backend", "ray", "--attempts", "0"), "--attempts must be at least 1"),
    ("timeout-inf", ("--backend", "ray", "--episode-timeout", "inf"), "--episode-timeout must be a finite number"),
    ("workers-zero", ("--backend", "ray", "--workers", "0"), "--workers must be at least 1"),
]


@pytest.fixture
def box(tmp_path, capsys, monkeypatch):
    return Sandbox(tmp_path, capsys, monkeypatch)


@pytest.mark.parametrize("case, extra, match", CASES, ids=[c[0] for c in CASES])
def test_bad_backend_options(box, case, extra, match):
    box.expect_error(*BASE, *extra, match=match)


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray is not installed: pip install 'bklva[ray]'")
def test_an_address_where_no_ray_listens_fails_in_seconds(box):
    with socket.socket() as s:  # a port nothing listens on: bound, never listening
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        box.expect_error(*BASE, "--backend", "ray", "--ray-address", f"127.0.0.1:{port}",
                         match=f"cannot reach the Ray cluster at 127.0.0.1:{port}", allowed=("ev",))
