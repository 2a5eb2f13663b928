"""What a model call takes and gives back; shared by the client, perceivers and translators."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol


@dataclass(frozen=True)
class ModelConfig:
    """Which model, where, and how to call it.

    ``api_key`` falls back to ``OPENAI_API_KEY`` and ``base_url`` to ``OPENAI_BASE_URL``;
    a local server needs no real key (any non-empty string is sent). The key is never
    written to a log, a cache file or a record.
    """

    model: str
    base_url: str | None = None
    api_key: str | None = field(default=None, repr=False)
    timeout: float = 60.0  # seconds per request, every retry and wait between them included
    max_retries: int = 4  # on rate limits, server errors, timeouts, connection failures
    backoff: float = 0.5  # first retry delay in seconds, doubled each time
    concurrency: int = 4  # requests in flight at once, per client
    cache_dir: str | None = None  # None: ~/.cache/bklva/models (or $BKLVA_CACHE)
    temperature: float = 0.0
    max_tokens: int = 512


@dataclass(frozen=True)
class ChatChoice:
    """One of the choices of a reply asked for ``n`` of them (``ChatResult.choices``)."""

    text: str
    finish_reason: str | None = None
    logprobs: tuple | None = None


@dataclass(frozen=True)
class ChatResult:
    text: str
    cached: bool
    input_tokens: int
    output_tokens: int
    latency: float  # seconds; 0 for a cache hit
    finish_reason: str | None = None
    structured: str | None = None  # the response_format kind the server accepted ("json_schema", "json_object", "text")
    # Per output token (token, logprob, ((alternative, logprob), ...)) when asked for and the
    # server sent them; None otherwise.
    logprobs: tuple | None = None
    # Every choice of the reply, the first being (text, finish_reason, logprobs) above; a reply
    # asked for n > 1 may hold fewer (a server that ignores n sends one). Empty for n = 1.
    choices: tuple[ChatChoice, ...] = ()


@dataclass
class Accounting:
    """Running totals for one episode or evaluation."""

    calls: int = 0  # requests sent to a server
    cache_hits: int = 0
    input_tokens: int = 0
    output_tokens: int = 0
    latency: float = 0.0
    retries: int = 0
    failures: int = 0

    def add(self, r: ChatResult) -> None:
        if r.cached:
            self.cache_hits += 1
        else:
            self.calls += 1
            self.input_tokens += r.input_tokens
            self.output_tokens += r.output_tokens
            self.latency += r.latency

    def as_dict(self) -> dict[str, Any]:
        return {"calls": self.calls, "cache_hits": self.cache_hits, "input_tokens": self.input_tokens,
                "output_tokens": self.output_tokens, "latency_seconds": round(self.latency, 3),
                "retries": self.retries, "failures": self.failures}


class ChatModel(Protocol):
    """The one method perceivers and translators need."""

    accounting: Accounting

    def chat(
        self,
        messages: list[dict[str, Any]],
        *,
        temperature: float | None = None,
        max_tokens: int | None = None,
        json_schema: dict[str, Any] | None = None,
        sample: int = 0,
        logprobs: bool = False,
        n: int = 1,
    ) -> ChatResult:
        """One chat completion. ``messages`` in OpenAI form (content may hold text and
        ``image_url`` parts with base64 data URLs). ``json_schema`` asks for structured output
        (falling back to JSON mode, then plain text, where the server does not support it).
        ``sample`` distinguishes repeated samples of the same prompt in the cache.
        ``logprobs`` asks for the output tokens' log-probabilities (``ChatResult.logprobs``);
        a server that refuses or ignores them gives None, never an error.
        ``n`` asks for that many choices in one request (``ChatResult.choices``); a server that
        ignores it sends fewer, a server that refuses it is asked for one, from then on.
        Raises ``bklva.errors.ModelError`` when the server cannot be reached or keeps failing."""
        ...
