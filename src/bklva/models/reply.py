"""The one place a chat-completion reply from a server is read and checked.

``read_completion(body)`` takes the raw body bytes a server sent for ``/chat/completions`` and
gives the choices and token counts, or raises one ``ModelError`` that says what was wrong
(not JSON, nested too deep, ``choices`` not a list, ``usage`` with a string or ``Infinity`` ...).
The openai client's own models accept any shape without checking it, so bklva reads the body
itself: no other exception can come out of a reply, whatever the server sends.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

from bklva.errors import ModelError
from bklva.models.types import ChatChoice

MAX_REPLY_BYTES = 32 * 1024 * 1024  # a chat reply is text; more than this is not one
MAX_TOKENS_COUNT = 2**53  # token counts above this are not counts (and lose precision as floats)
_SHOWN = 200  # characters of an unreadable body quoted in the message


@dataclass(frozen=True)
class Completion:
    choices: tuple[ChatChoice, ...]  # at least one
    refusal: str | None  # the first choice's refusal, when the model refused
    input_tokens: int
    output_tokens: int


class _Bad(Exception):
    """What is wrong with the reply, in words (becomes the ModelError's message)."""


def _reject_constant(name: str) -> float:
    raise _Bad(f"the JSON holds {name}, which is not a number")


def _tokens(usage: dict, name: str) -> int:
    v = usage.get(name)
    if v is None:
        return 0
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _Bad(f"usage.{name} is {_short(v)}, not a whole number")
    if isinstance(v, float) and not v.is_integer():
        raise _Bad(f"usage.{name} is {v!r}, not a whole number")
    if not 0 <= v < MAX_TOKENS_COUNT:
        raise _Bad(f"usage.{name} is {_short(v)}, outside 0 to 2^53")
    return int(v)


def _short(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def _text(content: Any, where: str) -> str:
    if content is None:
        return ""
    if isinstance(content, str):
        return content
    if isinstance(content, list):  # content parts, as some servers send them
        out = []
        for part in content:
            if isinstance(part, str):
                out.append(part)
            elif isinstance(part, dict) and isinstance(part.get("text"), str):
                out.append(part["text"])
            else:
                raise _Bad(f"{where}.content holds a part that is not text: {_short(part)}")
        return "".join(out)
    raise _Bad(f"{where}.content is {_short(content)}, not text")


def _choice(c: Any, i: int) -> tuple[ChatChoice, str | None]:
    where = f"choices[{i}]"
    if not isinstance(c, dict):
        raise _Bad(f"{where} is {_short(c)}, not an object")
    msg = c.get("message")
    if msg is None:
        msg = {}
    if not isinstance(msg, dict):
        raise _Bad(f"{where}.message is {_short(msg)}, not an object")
    finish = c.get("finish_reason")
    if finish is not None and not isinstance(finish, str):
        raise _Bad(f"{where}.finish_reason is {_short(finish)}, not text")
    refusal = msg.get("refusal")
    if refusal is not None and not isinstance(refusal, str):
        raise _Bad(f"{where}.message.refusal is {_short(refusal)}, not text")
    text = _text(msg.get("content"), f"{where}.message")
    if refusal:
        return ChatChoice(refusal, "refusal", None), refusal
    return ChatChoice(text, finish, token_logprobs(c.get("logprobs"))), None


def _parse(body: bytes | str) -> Completion:
    if isinstance(body, bytes):
        if len(body) > MAX_REPLY_BYTES:
            raise _Bad(f"the body is {len(body)} bytes, more than a reply can be")
        try:
            body = body.decode("utf-8")
        except UnicodeDecodeError:
            raise _Bad("the body is not UTF-8 text") from None
    try:
        doc = json.loads(body, parse_constant=_reject_constant)
    except RecursionError:
        raise _Bad("the JSON is nested too deep") from None
    except ValueError:
        raise _Bad(f"the body is not JSON: {body[:_SHOWN]!r}") from None
    if not isinstance(doc, dict):
        raise _Bad(f"the body is {_short(doc)}, not a JSON object")
    choices = doc.get("choices")
    if choices is None and "error" in doc:
        err = doc["error"]
        msg = err.get("message") if isinstance(err, dict) else err
        raise _Bad(f"it answered with an error: {_short(msg)}")
    if not isinstance(choices, list):
        raise _Bad(f"choices is {_short(choices)}, not a list")
    if not choices:
        raise _Bad("no choices")
    read = [_choice(c, i) for i, c in enumerate(choices)]
    usage = doc.get("usage")
    if usage is None:
        usage = {}
    if not isinstance(usage, dict):
        raise _Bad(f"usage is {_short(usage)}, not an object")
    return Completion(tuple(c for c, _ in read), read[0][1],
                      _tokens(usage, "prompt_tokens"), _tokens(usage, "completion_tokens"))


def read_completion(body: bytes | str, where: str = "the model server") -> Completion:
    """The choices and token counts of a chat-completion body; one ``ModelError`` for anything else.

    ``where`` names the server in the message (a URL already without credentials)."""
    try:
        return _parse(body)
    except _Bad as e:
        raise ModelError(f"model server at {where} sent a malformed chat completion: {e}") from None


def token_logprobs(lp: Any) -> tuple | None:
    """Per output token ``(token, logprob, ((alternative, logprob), ...))`` from a choice's ``logprobs``.

    Reads OpenAI's chat form (``content``: tokens with ``top_logprobs`` lists) and the completion
    form some OpenAI-compatible servers send in chat replies (``tokens``, ``token_logprobs``,
    ``top_logprobs`` as dicts); anything else, or nothing, is None (log-probabilities only weigh
    an answer: a reply is not rejected for them). Never raises.
    """
    if lp is None:
        return None
    try:
        data = lp.model_dump() if hasattr(lp, "model_dump") else dict(lp)
        content = data.get("content")
        if content:
            out = tuple((str(t["token"]), _logprob(t["logprob"]),
                         tuple((str(a["token"]), _logprob(a["logprob"])) for a in (t.get("top_logprobs") or ())))
                        for t in content)
            return out
        tokens, values = data.get("tokens"), data.get("token_logprobs")
        if tokens and values and len(tokens) == len(values):
            tops = data.get("top_logprobs") or [None] * len(tokens)
            if len(tops) != len(tokens):
                return None
            return tuple((str(t), _logprob(v if v is not None else -math.inf),
                          tuple((str(a), _logprob(b)) for a, b in (top or {}).items()))
                         for t, v, top in zip(tokens, values, tops))
    except (TypeError, ValueError, KeyError, AttributeError, OverflowError):
        return None
    return None


def _logprob(v: Any) -> float:
    """A log-probability: a real number at most 0 (or -inf); anything else is not one."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise TypeError("a log-probability is a number")
    x = float(v)
    if math.isnan(x) or x > 1e-6:
        raise ValueError("a log-probability is at most 0")
    return min(x, 0.0)
