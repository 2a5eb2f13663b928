"""Property-based fuzzing of what a model server may send back, through bklva's one reply reader.

Every body - any bytes, any JSON, chat completions with a field of the wrong kind - gives a
reply or one ``ModelError`` (``bklva.models.reply.read_completion``), never another exception,
never a hang; the token log-probabilities of any shape give a tuple or None; the perceiver's
readers of a reply's text never raise; and a URL's credentials never survive ``redact_url``.
The budget is the seeded "ci" profile (tests/conftest.py); ``--hypothesis-profile=long`` runs more.
"""

from __future__ import annotations

import json
import math

from hypothesis import given
from hypothesis import strategies as st

from fuzz import no_hang

from bklva.errors import ModelError
from bklva.models.reply import Completion, read_completion, token_logprobs
from bklva.models.secrets import REDACTED, check_server_url, redact_url, scrub, url_secrets
from bklva.perception.vlm import answer_probabilities, parse_answers

# JSON values, with the odd numbers a server may send (huge, negative, fractional)
scalars = st.one_of(st.none(), st.booleans(), st.integers(-(2**70), 2**70),
                    st.floats(allow_nan=False, allow_infinity=False), st.text(max_size=30))
json_values = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=12), inner, max_size=4)), max_leaves=20)


def field(value_strategy):
    """A chat-completion field: usually right, sometimes any JSON at all, sometimes missing."""
    return st.one_of(value_strategy, json_values)


messages = st.fixed_dictionaries({}, optional={
    "role": field(st.just("assistant")),
    "content": field(st.one_of(st.text(max_size=60), st.lists(st.fixed_dictionaries({"type": st.just("text"),
                                                                                       "text": st.text(max_size=20)}),
                                                               max_size=3))),
    "refusal": field(st.one_of(st.none(), st.text(max_size=20))),
})
logprobs = st.one_of(
    st.none(), json_values,
    st.fixed_dictionaries({"content": st.lists(st.fixed_dictionaries(
        {"token": field(st.text(max_size=5)), "logprob": field(st.floats(max_value=0)),
         "top_logprobs": field(st.lists(st.fixed_dictionaries({"token": st.text(max_size=5),
                                                               "logprob": field(st.floats(max_value=0))}),
                                        max_size=3))}), max_size=4)}),
    st.fixed_dictionaries({"tokens": field(st.lists(st.text(max_size=5), max_size=4)),
                           "token_logprobs": field(st.lists(st.one_of(st.none(), st.floats()), max_size=4)),
                           "top_logprobs": field(st.lists(st.dictionaries(st.text(max_size=5), st.floats(),
                                                                          max_size=3), max_size=4))}),
)
choices = st.fixed_dictionaries({}, optional={"index": field(st.integers(0, 5)), "message": field(messages),
                                              "finish_reason": field(st.sampled_from(["stop", "length"])),
                                              "logprobs": logprobs})
usage = st.fixed_dictionaries({}, optional={"prompt_tokens": field(st.integers(0, 10**6)),
                                            "completion_tokens": field(st.integers(0, 10**6))})
completions = st.fixed_dictionaries({}, optional={"id": field(st.text(max_size=10)),
                                                  "choices": field(st.lists(field(choices), max_size=3)),
                                                  "usage": field(usage), "error": json_values})


def _check(body) -> None:
    with no_hang():
        try:
            c = read_completion(body, "http://127.0.0.1:1/v1")
        except ModelError as e:
            assert "\n" not in e.message and e.message.startswith("model server at http://127.0.0.1:1/v1 sent")
            return
    assert isinstance(c, Completion) and c.choices
    assert all(isinstance(ch.text, str) for ch in c.choices)
    assert isinstance(c.input_tokens, int) and 0 <= c.input_tokens < 2**53
    assert isinstance(c.output_tokens, int) and 0 <= c.output_tokens < 2**53
    for ch in c.choices:
        assert ch.logprobs is None or all(isinstance(t, str) and v <= 0 for t, v, _ in ch.logprobs)


@given(completions)
def test_any_chat_completion_shape_is_a_reply_or_one_model_error(doc):
    _check(json.dumps(doc).encode())


@given(st.binary(max_size=300))
def test_any_bytes_are_a_reply_or_one_model_error(body):
    _check(body)


@given(st.text(max_size=300))
def test_any_text_is_a_reply_or_one_model_error(body):
    _check(body)


@given(st.integers(1, 200_000), st.sampled_from("[{"), st.booleans())
def test_deep_nesting_and_json_constants_are_one_model_error(depth, bracket, constant):
    close = "]" if bracket == "[" else "}"
    inner = ('"a": ' if bracket == "{" else "")
    body = (bracket + inner) * depth + ("NaN" if constant else "1") + close * depth
    _check(body.encode())
    _check(('{"choices": [{"message": {"content": "x"}}], "usage": {"prompt_tokens": %s}}'
            % ("Infinity" if constant else "-Infinity")).encode())


@given(logprobs)
def test_token_logprobs_of_any_shape_are_a_tuple_or_none(lp):
    with no_hang():
        out = token_logprobs(lp)
    assert out is None or isinstance(out, tuple)


@given(st.text(max_size=400), st.integers(0, 8),
       st.one_of(st.none(), st.lists(st.tuples(st.text(max_size=6), st.floats(), st.lists(
           st.tuples(st.text(max_size=6), st.floats()), max_size=3)), max_size=20)))
def test_the_perceivers_readers_of_a_reply_never_raise(text, n, lp):
    with no_hang():
        answers, complete = parse_answers(text, n)
        probs = answer_probabilities(text, lp, n)
    assert len(answers) == n and isinstance(complete, bool)
    assert all(1 <= k <= n and 0.0 <= p <= 1.0 and not math.isnan(p) for k, p in probs.items())


# "ZQ" first: a secret that is a piece of the rest of the URL ("versio") would prove nothing
secret = st.text(st.characters(codec="ascii", categories=("L", "N")), min_size=6, max_size=20).map("ZQ".__add__)


@given(secret, secret, st.sampled_from(["http", "https", "ray"]), st.sampled_from(["api-key", "key", "token", "x"]))
def test_no_credential_survives_redaction(user, key, scheme, param):
    url = f"{scheme}://{user}:{key}@example.org:8080/v1?{param}={key}&api-version=2024-01"
    with no_hang():
        shown = redact_url(url)
        secrets = url_secrets(url)
    assert key not in shown and user not in shown
    assert shown.startswith(f"{scheme}://{REDACTED}@example.org:8080/v1?")
    assert REDACTED in shown and "api-version=2024-01" in shown
    assert key not in scrub(f"the server said: {key} / {url}", secrets)


@given(st.one_of(st.text(max_size=200), st.builds("http://{}:{}@{}:{}/v1".format, st.text(max_size=10),
                                                   st.text(max_size=10), st.text(max_size=10), st.text(max_size=6))))
def test_redaction_and_the_url_check_of_any_text_never_raise(text):
    with no_hang():
        assert isinstance(redact_url(text), str)
        url_secrets(text)
        try:
            check_server_url(text)
        except ModelError as e:
            assert "\n" not in e.message
