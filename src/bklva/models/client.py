"""A ChatModel over any OpenAI-compatible chat-completions server, with retries, a disk cache
and accounting. The API key never reaches a log, an exception, the cache or a repr."""

from __future__ import annotations

import base64
import binascii
import contextlib
import copy
import functools
import hashlib
import json
import logging
import os
import random
import re
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Self

from bklva.errors import BklvaError, ModelError
from bklva.models.reply import MAX_REPLY_BYTES, read_completion, token_logprobs  # noqa: F401  (token_logprobs: re-exported)
from bklva.models.secrets import check_server_url, redact_url, scrub, url_secrets
from bklva.models.types import Accounting, ChatChoice, ChatResult, ModelConfig
from bklva.outputs import parse_json, read_bytes

log = logging.getLogger("bklva.models")

# Sent to a local server that wants no key: the openai client refuses an empty one.
PLACEHOLDER_KEY = "sk-no-key-required"
CACHE_VERSION = 1  # bump when the cache key or file layout changes

# Structured-output attempts, most to least precise; the second is llama.cpp's dialect.
_MODES = ("json_schema", "json_object_schema", "json_object", "text")
_MODE_KIND = {"json_schema": "json_schema", "json_object_schema": "json_object",
              "json_object": "json_object", "text": "text"}


class _FormatRejected(Exception):
    """The server refused the response_format we sent; try the next mode."""


class _Expired(Exception):
    """The request's deadline passed while it waited for a free slot or for the reply."""


class _Refused(ModelError):
    """The server answered 4xx (not 429): ``detail`` is its reason, for ``_drop_refused``."""

    def __init__(self, message: str, detail: str):
        super().__init__(message)
        self.detail = detail


class _TooLarge(Exception):
    """A reply body grew past MAX_REPLY_BYTES."""


MAX_CHOICES = 128  # choices one request may ask for
_local = threading.local()  # the deadline of the request the current worker thread sends


def _caused_by(e: BaseException, kind: type) -> bool:
    seen = 0
    while e is not None and seen < 10:
        if isinstance(e, kind):
            return True
        e, seen = e.__cause__ or e.__context__, seen + 1
    return False


@functools.lru_cache(maxsize=None)
def _deadline_stream(http: Any) -> type:
    """A SyncByteStream of ``http`` (the HTTP library's module) that stops at the worker's deadline
    (with the library's own ReadTimeout, which the openai client reports as a timeout) and size limit."""

    class DeadlineStream(http.SyncByteStream):
        def __init__(self, inner: Any, deadline: float):
            self.inner, self.deadline = inner, deadline

        def __iter__(self):
            size = 0
            for chunk in self.inner:
                size += len(chunk)
                if size > MAX_REPLY_BYTES:
                    raise _TooLarge
                if time.monotonic() > self.deadline:
                    raise http.ReadTimeout("the reply did not arrive within the request's timeout")
                yield chunk

        def close(self) -> None:
            self.inner.close()

    return DeadlineStream


def _bound_body(response: Any) -> None:
    """httpx response hook: read the body under the deadline of the request the worker sends."""
    deadline = getattr(_local, "deadline", None)
    if deadline is None:
        return
    http = sys.modules[type(response).__module__.partition(".")[0]]  # httpx or httpx2, as openai uses
    response.stream = _deadline_stream(http)(response.stream, deadline)


def _capped(timeout: float | None) -> float | None:
    """One socket operation's ``timeout``, cut to what is left of the worker's request deadline."""
    deadline = getattr(_local, "deadline", None)
    if deadline is None:
        return timeout
    left = max(0.001, deadline - time.monotonic())
    return left if timeout is None else min(timeout, left)


class _BoundedStream:
    """A network stream of the HTTP library whose every read and write ends by the deadline of
    the request the worker thread sends (``_capped``). The library's own timeout applies to one
    socket operation, so a server trickling its headers a byte at a time never reaches it."""

    def __init__(self, inner: Any):
        self._inner = inner

    def read(self, max_bytes: int, timeout: float | None = None) -> bytes:
        return self._inner.read(max_bytes, _capped(timeout))

    def write(self, buffer: bytes, timeout: float | None = None) -> None:
        self._inner.write(buffer, _capped(timeout))

    def close(self) -> None:
        self._inner.close()

    def start_tls(self, ssl_context: Any, server_hostname: str | None = None, timeout: float | None = None) -> Any:
        return _BoundedStream(self._inner.start_tls(ssl_context, server_hostname, _capped(timeout)))

    def get_extra_info(self, info: str) -> Any:
        return self._inner.get_extra_info(info)


class _BoundedBackend:
    """The HTTP library's network backend, handing out ``_BoundedStream`` s."""

    def __init__(self, inner: Any):
        self._inner = inner

    def connect_tcp(self, host: str, port: int, timeout: float | None = None, local_address: str | None = None,
                    socket_options: Any = None) -> _BoundedStream:
        return _BoundedStream(self._inner.connect_tcp(host, port, _capped(timeout), local_address, socket_options))

    def connect_unix_socket(self, path: str, timeout: float | None = None, socket_options: Any = None) -> _BoundedStream:
        return _BoundedStream(self._inner.connect_unix_socket(path, _capped(timeout), socket_options))

    def sleep(self, seconds: float) -> None:
        self._inner.sleep(seconds)


def _bound_socket_io(http_client: Any) -> bool:
    """Make every socket operation of ``http_client`` end by its request's deadline, so that the
    worker thread of a request ends at the deadline too, whatever the server does.

    The HTTP library (httpx, or openai's httpx2) takes a network backend only on its connection
    pool (httpcore's public ``network_backend``), and its transport builds that pool itself: the
    pools are reached through the transports' attributes. Where a version has other attributes,
    nothing changes (False): the caller is still bounded, only the worker may outlive it."""
    transports = [getattr(http_client, "_transport", None), *(getattr(http_client, "_mounts", None) or {}).values()]
    wrapped = False
    for transport in transports:
        pool = getattr(transport, "_pool", None)
        backend = getattr(pool, "_network_backend", None)
        if backend is not None:
            if not isinstance(backend, _BoundedBackend):
                pool._network_backend = _BoundedBackend(backend)
            wrapped = True
    return wrapped


_rate_limiter = None  # one limiter for every client of this process (bklva.models.ratelimit)


def set_rate_limiter(limiter):
    """Make every request attempt of this process wait for a slot of ``limiter`` (None: no limit).

    ``limiter.reserve()`` returns the seconds to wait; see ``bklva.models.ratelimit``.
    Returns the limiter it replaces.
    """
    global _rate_limiter
    previous, _rate_limiter = _rate_limiter, limiter
    return previous


def default_cache_dir() -> Path:
    env = os.environ.get("BKLVA_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "bklva" / "models"


def _hash_image_url(url: str) -> str:
    """A data URL becomes the SHA-256 of its decoded bytes; other URLs stay as they are."""
    if not url.startswith("data:"):
        return url
    _, _, payload = url.partition(",")
    try:
        raw = base64.b64decode(payload, validate=False)
    except (binascii.Error, ValueError):
        raw = payload.encode()
    return "sha256:" + hashlib.sha256(raw).hexdigest()


def normalise_messages(messages: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """A copy of ``messages`` with every image data URL replaced by the hash of its bytes,
    so cache keys and cache files stay small and do not depend on base64 formatting."""
    out = copy.deepcopy(messages)
    for m in out:
        content = m.get("content")
        if not isinstance(content, list):
            continue
        for part in content:
            if not isinstance(part, dict) or part.get("type") != "image_url":
                continue
            img = part.get("image_url")
            if isinstance(img, dict) and isinstance(img.get("url"), str):
                img["url"] = _hash_image_url(img["url"])
            elif isinstance(img, str):
                part["image_url"] = _hash_image_url(img)
    return out


def _schema_prompt(schema: dict[str, Any]) -> dict[str, Any]:
    return {"role": "system",
            "content": "Reply with only a JSON object, no other text, that matches this JSON Schema:\n"
                       + json.dumps(schema, sort_keys=True)}


class OpenAIChat:
    """``ChatModel`` for OpenAI and OpenAI-compatible servers (llama.cpp, vLLM, ...).

    ``use_cache=False`` skips the disk cache entirely (neither read nor written)."""

    def __init__(self, config: ModelConfig, *, use_cache: bool = True):
        if config.concurrency < 1:
            raise ModelError(f"concurrency must be at least 1, got {config.concurrency}")
        if config.max_retries < 0:
            raise ModelError(f"max_retries must be 0 or more, got {config.max_retries}")
        key = config.api_key or os.environ.get("OPENAI_API_KEY") or None
        base_url = config.base_url or os.environ.get("OPENAI_BASE_URL") or None
        if not key and not base_url:
            raise ModelError("no API key: set OPENAI_API_KEY or pass --base-url for a local server")
        import openai  # heavy (about 1 s): loaded when a client is made, not with every command

        self.config = config
        self.accounting = Accounting()
        self._openai = openai
        # Kept only to scrub them from replies and server-provided error text, never printed:
        # the key and whatever credentials the URL carries (user-info, query values).
        self.__secret = key or PLACEHOLDER_KEY
        self.__secrets = tuple(s for s in (key, *url_secrets(base_url)) if s and s != PLACEHOLDER_KEY)
        # Every body is read through a deadline (see _bound_body): httpx's timeouts bound each
        # read, so a server that trickles a byte every half second would never time out.
        if base_url is not None:
            check_server_url(base_url)
        http_client = openai.DefaultHttpxClient(event_hooks={"response": [_bound_body]})
        _bound_socket_io(http_client)  # and every socket read, so a request's worker ends by its deadline
        try:
            self._client = openai.OpenAI(base_url=base_url, api_key=self.__secret,
                                         timeout=config.timeout, max_retries=0, http_client=http_client)
        except Exception as e:  # the HTTP library's own URL checks, whatever they are named
            raise ModelError(f"cannot use the model server URL {redact_url(base_url)}: "
                             f"{type(e).__name__}") from None
        # The address as recorded and printed: without credentials (bklva.models.secrets).
        self.base_url = redact_url(str(self._client.base_url).rstrip("/"))
        self.cache_dir = Path(config.cache_dir) if config.cache_dir else default_cache_dir()
        self.use_cache = use_cache
        self._sem = threading.BoundedSemaphore(config.concurrency)
        self._lock = threading.Lock()  # guards accounting and the remembered structured mode
        self._first_mode = 0  # index into _MODES: modes below it were rejected by this server
        self._logprobs_ok = True  # False once the server refused log-probabilities
        self._n_ok = True  # False once the server refused n > 1 choices

    def __repr__(self) -> str:
        return f"OpenAIChat(model={self.config.model!r}, base_url={self.base_url!r})"

    def close(self) -> None:
        self._client.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the ChatModel method -------------------------------------------------------------

    def chat(self, messages: list[dict[str, Any]], *, temperature: float | None = None,
             max_tokens: int | None = None, json_schema: dict[str, Any] | None = None,
             sample: int = 0, logprobs: bool = False, n: int = 1) -> ChatResult:
        """One chat completion; see ``bklva.models.types.ChatModel.chat``."""
        temperature = self.config.temperature if temperature is None else temperature
        max_tokens = self.config.max_tokens if max_tokens is None else max_tokens
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_CHOICES:
            raise ModelError(f"a request asks for 1 to {MAX_CHOICES} choices, not {n!r}")
        if n > 1 and not self._n_ok:
            n = 1  # this server refused n before: one choice, as the caller then sees
        fields = self._key_fields(messages, temperature, max_tokens, json_schema, sample)
        if logprobs:
            fields["logprobs"] = TOP_LOGPROBS  # only then: keys of calls without log-probabilities stay as they were
        if n > 1:
            fields["n"] = n  # likewise
        key = _digest(fields)
        if self.use_cache:
            hit = self._cache_read(key)
            if hit is not None:
                log.debug("cache hit %s (%s)", key[:12], self.config.model)
                with self._lock:
                    self.accounting.add(hit)
                return hit
        try:
            result = self._complete(messages, temperature, max_tokens, json_schema, logprobs, n)
        except ModelError:
            with self._lock:
                self.accounting.failures += 1
            raise
        with self._lock:
            self.accounting.add(result)
        if self.use_cache:
            self._cache_write(key, fields, result)
        return result

    # -- cache ----------------------------------------------------------------------------

    def _key_fields(self, messages: list[dict[str, Any]], temperature: float, max_tokens: int,
                    json_schema: dict[str, Any] | None, sample: int) -> dict[str, Any]:
        return {"v": CACHE_VERSION, "model": self.config.model, "base_url": self.base_url,
                "messages": normalise_messages(messages), "temperature": temperature,
                "max_tokens": max_tokens, "json_schema": json_schema, "sample": sample}

    def cache_key(self, messages: list[dict[str, Any]], *, temperature: float, max_tokens: int,
                  json_schema: dict[str, Any] | None = None, sample: int = 0) -> str:
        """The SHA-256 naming this call's cache file (the key is never part of it)."""
        return _digest(self._key_fields(messages, temperature, max_tokens, json_schema, sample))

    def cache_path(self, key: str) -> Path:
        # Two-letter fan-out keeps directories small over long evaluations.
        return self.cache_dir / key[:2] / f"{key}.json"

    def _cache_read(self, key: str) -> ChatResult | None:
        path = self.cache_path(key)
        try:
            # Read as any file bklva did not just write: a regular file only (a FIFO would block),
            # nesting bounded; whatever is wrong with it is a miss.
            data = parse_json(read_bytes(path, "a cache file"))
            r = data["result"]
            choices = tuple(ChatChoice(str(c["text"]), c.get("finish_reason"), _stored_logprobs(c.get("logprobs")))
                            for c in r.get("choices") or ())
            return ChatResult(text=str(r["text"]), cached=True, input_tokens=int(r["input_tokens"]),
                              output_tokens=int(r["output_tokens"]), latency=0.0,
                              finish_reason=r.get("finish_reason"), structured=r.get("structured"),
                              logprobs=_stored_logprobs(r.get("logprobs")), choices=choices)
        except BklvaError as e:
            if path.exists():
                log.debug("ignoring unreadable cache file %s: %s", path, e.message)
            return None
        except (OSError, ValueError, KeyError, TypeError, AttributeError, RecursionError) as e:
            # A half-written or hand-edited file: treat as a miss; the next write replaces it.
            log.debug("ignoring unreadable cache file %s: %s", path, type(e).__name__)
            return None

    def _cache_write(self, key: str, fields: dict[str, Any], result: ChatResult) -> None:
        path = self.cache_path(key)
        record = {"key": key, "request": fields,
                  "result": {"text": result.text, "input_tokens": result.input_tokens,
                             "output_tokens": result.output_tokens, "latency": result.latency,
                             "finish_reason": result.finish_reason, "structured": result.structured,
                             "logprobs": _storable_logprobs(result.logprobs),
                             "choices": [{"text": c.text, "finish_reason": c.finish_reason,
                                          "logprobs": _storable_logprobs(c.logprobs)} for c in result.choices]},
                  "created": time.time()}
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".json")
            try:
                with os.fdopen(fd, "w", encoding="utf-8") as f:
                    json.dump(record, f, ensure_ascii=False, indent=1)
                os.replace(tmp, path)  # readers see the old file or the new one, never half
            except BaseException:
                with contextlib.suppress(OSError):
                    os.unlink(tmp)
                raise
        except OSError as e:
            # A read-only or full disk must not lose a paid-for answer: return it uncached.
            log.debug("could not write cache file %s: %s", path, e)

    # -- requests -------------------------------------------------------------------------

    def _complete(self, messages: list[dict[str, Any]], temperature: float, max_tokens: int,
                  json_schema: dict[str, Any] | None, logprobs: bool = False, n: int = 1) -> ChatResult:
        start = time.monotonic()
        deadline = start + self.config.timeout  # one deadline for every mode and attempt
        if json_schema is None:
            while True:
                lp = logprobs and self._logprobs_ok
                try:
                    body = self._send(messages, temperature, max_tokens, None, None, deadline, logprobs=lp, n=n)
                    return self._result(body, time.monotonic() - start, None, n)
                except _Refused as e:
                    if not self._drop_refused(e, lp, n):
                        raise
                    n = 1 if not self._n_ok else n
        with self._lock:
            i = self._first_mode
        while True:
            mode = _MODES[i]
            try:
                body = self._send(messages, temperature, max_tokens, json_schema, mode, deadline, n=n)
                return self._result(body, time.monotonic() - start, _MODE_KIND[mode], n)
            except _FormatRejected as e:
                log.debug("server %s rejected response_format %s: %s", self.base_url, mode, e)
                i += 1
                with self._lock:
                    self._first_mode = max(self._first_mode, i)  # remembered for this client
            except _Refused as e:
                if not self._drop_refused(e, False, n):
                    raise
                n = 1

    def _drop_refused(self, e: _Refused, logprobs: bool, n: int) -> bool:
        """Whether the server refused only what it may lack (log-probabilities, n > 1): then this
        client stops asking for it, and the request is sent again without it."""
        detail = e.detail.lower()
        if logprobs and "logprob" in detail:
            log.debug("server %s refused logprobs: %s", self.base_url, e.detail)
            with self._lock:
                self._logprobs_ok = False
            return True
        if n > 1 and (re.search(r"(?<![\w-])n(?![\w-])", detail) or "choices" in detail):
            log.debug("server %s refused n=%d: %s", self.base_url, n, e.detail)
            with self._lock:
                self._n_ok = False
            return True
        return False

    def _request(self, messages: list[dict[str, Any]], temperature: float, max_tokens: int,
                 schema: dict[str, Any] | None, mode: str | None, logprobs: bool = False,
                 n: int = 1) -> dict[str, Any]:
        kw: dict[str, Any] = {"model": self.config.model, "messages": messages,
                              "temperature": temperature, "max_tokens": max_tokens}
        if n > 1:
            kw["n"] = n
        if logprobs:
            kw["logprobs"] = True
            kw["top_logprobs"] = TOP_LOGPROBS
        if schema is None or mode is None:
            return kw
        if mode == "json_schema":
            kw["response_format"] = {"type": "json_schema",
                                     "json_schema": {"name": "answer", "schema": schema, "strict": True}}
            return kw
        # JSON mode needs the schema in the prompt (OpenAI also demands the word "JSON" there).
        kw["messages"] = [_schema_prompt(schema), *messages]
        if mode == "json_object_schema":
            kw["response_format"] = {"type": "json_object", "schema": schema}
        elif mode == "json_object":
            kw["response_format"] = {"type": "json_object"}
        return kw

    def _send(self, messages: list[dict[str, Any]], temperature: float, max_tokens: int,
              schema: dict[str, Any] | None, mode: str | None, deadline: float, *, logprobs: bool = False,
              n: int = 1) -> bytes:
        oa = self._openai
        kw = self._request(messages, temperature, max_tokens, schema, mode, logprobs, n)
        attempts = self.config.max_retries + 1
        # ``timeout`` bounds the whole request: every attempt, the waits between them and the
        # wait for a free slot share one deadline, so a server that hangs costs ``timeout``
        # seconds, not (retries + 1) times it.
        budget = self.config.timeout
        for attempt in range(attempts):
            log.debug("request %s model=%s attempt=%d/%d response_format=%s", self.base_url,
                      self.config.model, attempt + 1, attempts, mode or "none")
            # Errors are built inside ``except`` and raised after it, so they carry no
            # __context__: the openai exception may quote a key the server echoed back.
            failure: Exception | None = None
            retry_after: float | None = None
            timed_out = ModelError(f"no answer from the model server at {self.base_url} within the "
                                   f"{budget:g} s timeout ({attempt + 1} attempt(s))")
            self._wait_for_slot(deadline, attempt, timed_out)
            try:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise _Expired
                return self._post(kw, deadline)
            except _Expired:
                failure = timed_out
            except oa.APIConnectionError as e:  # includes APITimeoutError
                why = "timed out" if isinstance(e, oa.APITimeoutError) else "connection failed"
                if _caused_by(e, _TooLarge):
                    failure = ModelError(f"model server at {self.base_url} sent a reply of more than "
                                         f"{MAX_REPLY_BYTES // 2**20} MiB")
                elif time.monotonic() >= deadline - 0.05:
                    failure = timed_out
                elif attempt + 1 == attempts:
                    failure = ModelError(f"cannot reach the model server at {self.base_url} "
                                         f"after {attempts} attempt(s): {why}")
            except oa.APIStatusError as e:
                status, detail = e.status_code, self._detail(e)
                why = f"HTTP {status}"
                if mode and mode != "text" and status in (400, 422, 500) and _mentions_format(detail):
                    failure = _FormatRejected(f"HTTP {status}: {detail}")
                elif status != 429 and status < 500:
                    failure = _Refused(f"model server at {self.base_url} answered HTTP {status}: {detail}", detail)
                elif attempt + 1 == attempts:
                    failure = ModelError(f"model server at {self.base_url} kept failing: HTTP {status} "
                                         f"after {attempts} attempt(s): {detail}")
                else:
                    retry_after = _retry_after(e)
            except _TooLarge:
                failure = ModelError(f"model server at {self.base_url} sent a reply of more than "
                                     f"{MAX_REPLY_BYTES // 2**20} MiB")
            except (oa.APIError, ValueError) as e:
                # An unparseable body (the client raises JSONDecodeError) will not improve by retrying.
                failure = ModelError(f"model server at {self.base_url} sent a response that could not "
                                     f"be read: {self._scrub(str(e))[:300]}")
            except Exception as e:  # whatever else the HTTP stack raises: one clear error, never a traceback
                failure = ModelError(f"the request to the model server at {self.base_url} failed: "
                                     f"{type(e).__name__}: {self._scrub(str(e))[:300]}")
            finally:
                self._sem.release()
            if failure is not None:
                raise failure
            delay = self.config.backoff * (2 ** attempt) * random.uniform(1.0, 1.25)
            if retry_after is not None:
                delay = max(delay, min(retry_after, 60.0))  # honour the server, within reason
            if time.monotonic() + delay >= deadline:
                # The next attempt could not start in time: stop now with the last failure.
                raise ModelError(f"model server at {self.base_url} kept failing ({why}) and the "
                                 f"{budget:g} s timeout leaves no time to retry ({attempt + 1} attempt(s))")
            with self._lock:
                self.accounting.retries += 1
            log.debug("retrying %s in %.2fs after %s", self.base_url, delay, why)
            time.sleep(delay)  # outside the semaphore, so other threads keep going
        raise AssertionError("unreachable")  # the last attempt returns or raises

    def _wait_for_slot(self, deadline: float, attempt: int, timed_out: ModelError) -> None:
        """Wait for the rate limiter's slot and one of this client's concurrent slots (then held:
        the caller releases it), or raise where the deadline comes first."""
        remaining = deadline - time.monotonic()
        limiter = _rate_limiter
        if limiter is not None and remaining > 0:
            wait = limiter.reserve()
            if wait >= remaining:
                raise ModelError(f"no answer from the model server at {self.base_url} within the "
                                 f"{self.config.timeout:g} s timeout: the request rate limit had no free slot "
                                 f"in time ({attempt + 1} attempt(s))")
            if wait > 0:
                time.sleep(wait)
            remaining = deadline - time.monotonic()
        if remaining <= 0 or not self._sem.acquire(timeout=remaining):
            raise timed_out

    def _post(self, kw: dict[str, Any], deadline: float) -> bytes:
        """The body of one request, sent from a worker thread that the caller waits for until ``deadline``.

        httpx bounds each read, not the request: a server that sends headers and then a byte every
        half second would hold the caller for as long as it likes. The worker's socket operations end
        at the same deadline (``_bound_socket_io``; its body reads also through ``_bound_body``), so
        the worker ends with the caller's wait, even where a server trickles its headers. The
        caller's own wait stays bounded where that cannot hold (a name lookup, another HTTP stack).
        """
        box: dict[str, Any] = {}
        done = threading.Event()
        create = self._client.chat.completions.with_raw_response.create

        def work() -> None:
            _local.deadline = deadline
            try:
                box["body"] = create(**kw, timeout=max(0.001, deadline - time.monotonic())).content
            except BaseException as e:  # handed to the caller, which sorts it out
                box["error"] = e
            finally:
                _local.deadline = None
                done.set()

        threading.Thread(target=work, daemon=True, name="bklva-model-request").start()
        if not done.wait(max(0.0, deadline - time.monotonic()) + 0.05):
            raise _Expired
        if "error" in box:
            raise box["error"]
        return box["body"]

    def _result(self, body: bytes, latency: float, structured: str | None, n: int = 1) -> ChatResult:
        """The reply, checked in one place (``bklva.models.reply``), with every known secret scrubbed."""
        try:
            c = read_completion(body, self.base_url)
        except ModelError as e:
            raise ModelError(self._scrub(e.message)) from None
        choices = tuple(ChatChoice(self._scrub(ch.text), ch.finish_reason, ch.logprobs) for ch in c.choices[:n])
        first = choices[0]
        return ChatResult(text=first.text, cached=False, input_tokens=c.input_tokens,
                          output_tokens=c.output_tokens, latency=latency, finish_reason=first.finish_reason,
                          structured=structured, logprobs=first.logprobs, choices=choices if n > 1 else ())

    # -- redaction ------------------------------------------------------------------------

    def _scrub(self, text: str) -> str:
        """Servers sometimes echo the key in an error message (OpenAI's 401 does, masked) or a reply."""
        return scrub(text, self.__secrets)

    def _detail(self, e: Any) -> str:
        body = getattr(e, "body", None)
        msg = None
        if isinstance(body, dict):
            err = body.get("error", body)
            msg = err.get("message") if isinstance(err, dict) else err
        text = str(msg) if msg else str(getattr(e, "message", "") or e)
        return self._scrub(" ".join(text.split()))[:500]


def _storable_logprobs(lp: tuple | None) -> list | None:
    return None if lp is None else [[t, v, [list(x) for x in top]] for t, v, top in lp]


def _stored_logprobs(lp: Any) -> tuple | None:
    return None if lp is None else tuple(
        (str(t), float(v), tuple((str(a), float(b)) for a, b in top)) for t, v, top in lp)


def _digest(fields: dict[str, Any]) -> str:
    blob = json.dumps(fields, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(blob.encode()).hexdigest()


TOP_LOGPROBS = 5  # alternatives asked per output token when log-probabilities are wanted


def _mentions_format(detail: str) -> bool:
    d = detail.lower()
    return any(w in d for w in ("response_format", "json_schema", "json_object"))


def _retry_after(e: Any) -> float | None:
    try:
        value = e.response.headers.get("retry-after")
        return float(value) if value is not None else None
    except (AttributeError, TypeError, ValueError):
        return None

