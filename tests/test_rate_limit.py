"""``--model-rate``: one request rate for every model call, across threads and worker processes.

(The Ray actor that does the same across a cluster is tested in tests/test_ray_backend.py.)
"""

from __future__ import annotations

import os
import time

import pytest

from bklva.errors import BklvaError, ModelError
from bklva.app.backends import LocalBackend
from bklva.models import client
from bklva.models.client import OpenAIChat, set_rate_limiter
from bklva.models.ratelimit import RateLimiter, RateSchedule, check_rate
from bklva.models.types import ModelConfig
from fake_openai import FakeOpenAI


def test_the_schedule_books_one_slot_per_interval():
    s = RateSchedule(60)  # one a second
    assert [s.reserve(10.0) for _ in range(3)] == [0.0, 1.0, 2.0]
    assert s.reserve(20.0) == 0.0  # idle time is not saved up into a burst
    assert s.reserve(20.5) == 0.5


@pytest.mark.parametrize("bad", [0, -1, float("nan"), float("inf"), True, "10"])
def test_a_rate_must_be_a_positive_finite_number(bad):
    with pytest.raises(BklvaError, match="--model-rate must be"):
        check_rate(bad)


def _paced_sends(n: int) -> tuple[int, list[float]]:
    """In a worker: ``n`` requests' send times as the installed limiter lets them go."""
    sends = []
    for _ in range(n):
        time.sleep(client._rate_limiter.reserve())
        sends.append(time.monotonic())
    return os.getpid(), sends


def test_one_rate_across_the_processes_of_the_local_pool():
    got = dict(LocalBackend(2).map(_paced_sends, [(4,), (4,)], rate_per_minute=240))  # a slot every 0.25 s
    assert len({pid for pid, _ in got.values()}) == 2 and os.getpid() not in {pid for pid, _ in got.values()}
    sends = sorted(t for _, ts in got.values() for t in ts)
    gaps = [b - a for a, b in zip(sends, sends[1:])]
    assert min(gaps) > 0.2, gaps
    assert client._rate_limiter is None  # nothing left installed in the driver


def test_the_client_waits_for_its_slot_and_gives_up_within_its_timeout():
    previous = set_rate_limiter(RateLimiter(120))  # a slot every 0.5 s
    try:
        with FakeOpenAI("ok") as server:
            model = OpenAIChat(ModelConfig(model="fake", base_url=server.base_url, timeout=120), use_cache=False)
            t0 = time.monotonic()
            for _ in range(3):
                model.chat([{"role": "user", "content": "hi"}])
            assert time.monotonic() - t0 >= 0.95 and server.requests == 3
            hurried = OpenAIChat(ModelConfig(model="fake", base_url=server.base_url, timeout=0.2), use_cache=False)
            with pytest.raises(ModelError, match="rate limit had no free slot"):
                for _ in range(3):
                    hurried.chat([{"role": "user", "content": "hi"}])
    finally:
        set_rate_limiter(previous)
