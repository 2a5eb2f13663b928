"""Credentials never leave bklva in a URL, a record, a cache file or an error line.

One place decides what counts as a credential in a URL and removes it: ``redact_url`` (for a
URL about to be stored or printed) and ``url_secrets`` (the values it removed, so that a
reply or error text that echoes one can be scrubbed with ``scrub``). Every place that records
or prints a model server's or a cluster's address goes through ``redact_url``; the model
client scrubs every reply and error text with the key it was given and the URL's secrets.

A URL's credentials are its user-info (``http://user:KEY@host``: the password, or a lone user
name, which some services use as the token) and the values of its query (``?api-key=KEY``).
Query values are all redacted except a few known harmless ones (``api-version``): guessing which
parameter names hold a key would be a list that is never complete.
"""

from __future__ import annotations

import base64
import re
from collections.abc import Iterable
from urllib.parse import parse_qsl, quote, unquote, urlsplit, urlunsplit

from bklva.errors import ModelError

REDACTED = "[redacted]"
# Query parameters that name a version or a format, never a credential; kept as they are.
_HARMLESS_QUERY = frozenset({"api-version", "api_version", "version", "format"})
# A URL with user-info inside free text: scheme://user[:pass]@
_USERINFO_IN_TEXT = re.compile(r"(?i)\b([a-z][a-z0-9+.-]*://)([^/@\s:]*)(:[^/@\s]*)?@")
# Shorter values ("none", "1234") would scrub ordinary words from replies; no real key is that
# short. (They are still removed from URLs: only the scrubbing of free text needs the bound.)
_MIN_SECRET = 8


def _split(url: str):
    try:
        return urlsplit(url)
    except ValueError:  # an unbalanced IPv6 bracket and the like
        return None


def redact_url(url: str | None) -> str | None:
    """``url`` without its credentials: user-info and query values become ``[redacted]``.

    None stays None; text that is not a URL with a host is returned with any embedded
    ``scheme://user:pass@`` removed. Never raises.
    """
    if url is None:
        return None
    text = str(url)
    parts = _split(text)
    if parts is None or not parts.netloc:
        return redact_text(text)
    netloc = parts.netloc
    if "@" in netloc:
        netloc = REDACTED + "@" + netloc.rpartition("@")[2]
    query = parts.query
    if query:
        pairs = parse_qsl(query, keep_blank_values=True)
        query = "&".join(f"{quote(k, safe='-_.')}={v if k.lower() in _HARMLESS_QUERY else REDACTED}"
                         for k, v in pairs) if pairs else REDACTED
    return urlunsplit((parts.scheme, netloc, parts.path, query, REDACTED if parts.fragment else ""))


def check_server_url(url: str) -> None:
    """Raise one ``ModelError`` unless ``url`` is an http(s) URL with a host and a valid port.

    The message shows the URL without its credentials, and not at all where it is not a URL
    (it might be a key pasted into the wrong option)."""
    parts = _split(str(url))
    why = None
    if parts is None or parts.scheme.lower() not in ("http", "https") or not parts.hostname:
        why = "is not an http:// or https:// URL with a host"
    else:
        try:
            parts.port  # noqa: B018  (raises ValueError for a port outside 0-65535 or not a number)
        except ValueError:
            why = "has no valid port"
    if why is not None:
        shown = redact_url(url) + " " if parts is not None and parts.netloc else ""
        raise ModelError(f"the model server URL {shown}{why}")


def url_secrets(url: str | None) -> tuple[str, ...]:
    """The credentials ``redact_url`` removes from ``url`` (raw and percent-decoded), to scrub echoes of them."""
    if not url:
        return ()
    parts = _split(str(url))
    if parts is None:
        return ()
    found: list[str] = []
    if "@" in parts.netloc:
        userinfo = parts.netloc.rpartition("@")[0]
        user, _, password = userinfo.partition(":")
        # HTTP clients send user-info as Basic auth: a server echoing that header echoes this
        found += [user, password, base64.b64encode(unquote(userinfo).encode()).decode()]
    for k, v in parse_qsl(parts.query, keep_blank_values=True):
        if k.lower() not in _HARMLESS_QUERY:
            found.append(v)
    if parts.fragment:
        found.append(parts.fragment)
    out: list[str] = []
    for s in found:
        for form in (s, unquote(s), quote(s, safe="")):
            if len(form) >= _MIN_SECRET and form not in out:
                out.append(form)
    return tuple(out)


def redact_text(text: str) -> str:
    """``text`` with every ``scheme://user:pass@`` inside it reduced to ``scheme://[redacted]@``."""
    return _USERINFO_IN_TEXT.sub(lambda m: m.group(1) + REDACTED + "@", text)


def scrub(text: str, secrets: Iterable[str]) -> str:
    """``text`` with every occurrence of each secret replaced by ``[redacted]`` (longest first)."""
    for s in sorted({s for s in secrets if s and len(s) >= _MIN_SECRET}, key=len, reverse=True):
        text = text.replace(s, REDACTED)
    return redact_text(text)
