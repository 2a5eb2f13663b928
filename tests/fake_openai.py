"""A fake OpenAI-compatible chat server on 127.0.0.1 that misbehaves on purpose.

Each mode is one way a real server fails or stalls (``trickle``: headers, then a byte every half
second; ``trickle-headers``: the headers themselves that slowly), or answers oddly (``echo-key``:
the request's key in the reply; ``body``: any 200 body, such as one of ``MALFORMED``; ``ok``
honours ``n`` unless ``honour_n=False``). The bodies follow the shapes OpenAI and
llama.cpp send ( see tests/recorded/README.md). The fault tests start it in a thread
and point ``bklva`` at it with ``--base-url``; it can also run on its own:
``python tests/fake_openai.py MODE`` prints its URL and serves until killed.
"""

from __future__ import annotations

import http.server
import json
import socket
import sys
import threading
import time

# mode -> what the server does with every chat request
MODES = ("ok", "500", "429", "401", "bad-json", "empty-choices", "prose", "hang", "drop", "trickle",
         "trickle-headers", "echo-key", "body")
# Bodies of 200 replies that are JSON but not a chat completion, for mode "body" (``body=``).
MALFORMED = {
    "choices-not-a-list": b'{"choices": "1. [Yes] fine"}',
    "choices-of-strings": b'{"choices": ["1. [Yes] fine"]}',
    "message-not-an-object": b'{"choices": [{"message": 5}]}',
    "content-a-number": b'{"choices": [{"message": {"content": 12}}]}',
    "usage-strings": b'{"choices": [{"message": {"content": "1. ok [Yes]"}}], '
                     b'"usage": {"prompt_tokens": "ten", "completion_tokens": "5"}}',
    "usage-infinity": b'{"choices": [{"message": {"content": "1. ok [Yes]"}}], '
                      b'"usage": {"prompt_tokens": Infinity, "completion_tokens": 5}}',
    "usage-a-list": b'{"choices": [{"message": {"content": "1. ok [Yes]"}}], "usage": [1, 2]}',
    "usage-negative": b'{"choices": [{"message": {"content": "1. ok [Yes]"}}], "usage": {"prompt_tokens": -3}}',
    "a-list": b'[1, 2, 3]',
    "deep": b'[' * 100_000 + b']' * 100_000,
    "not-utf8": b'{"choices": "\xff\xfe"}'.replace(b"\\xff\\xfe", b"\xff\xfe"),
    "error-in-200": b'{"error": {"message": "model overloaded"}}',
}


def _completion(*texts: str) -> bytes:
    return json.dumps({
        "id": "chatcmpl-fake", "object": "chat.completion", "created": 0, "model": "fake",
        "choices": [{"index": i, "message": {"role": "assistant", "content": text}, "finish_reason": "stop"}
                    for i, text in enumerate(texts)],
        "usage": {"prompt_tokens": 10, "completion_tokens": 5, "total_tokens": 15},
    }).encode()


def _error(status: int, message: str, kind: str) -> bytes:
    return json.dumps({"error": {"message": message, "type": kind, "code": status}}).encode()


class FakeOpenAI:
    """``FakeOpenAI(mode)``: ``.base_url``, ``.requests`` (how many chat requests arrived), ``.close()``."""

    def __init__(self, mode: str = "ok", *, hang_seconds: float = 30.0, retry_after: float = 0.2,
                 body: bytes = b"", trickle_seconds: float = 0.5, honour_n: bool = True,
                 reply: str = "1. [Yes] it looks so"):
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; modes: {', '.join(MODES)}")
        self.mode = mode
        self.requests = 0
        self.bodies: list[dict] = []  # the JSON of every chat request
        self.keys: list[str] = []  # the key each chat request carried
        self._stop = threading.Event()
        fake = self

        class Handler(http.server.BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def _send(self, status: int, body: bytes, headers: dict | None = None) -> None:
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(body)))
                for k, v in (headers or {}).items():
                    self.send_header(k, v)
                self.end_headers()
                self.wfile.write(body)

            def do_GET(self) -> None:  # /v1/models, for clients that look first
                self._send(200, json.dumps({"object": "list", "data": [{"id": "fake", "object": "model"}]}).encode())

            def _trickle(self, head: bytes, rest: bytes) -> None:
                """Send ``head`` now, then ``rest`` one byte every ``trickle_seconds`` until stopped."""
                self.wfile.write(head)
                self.wfile.flush()
                for i in range(len(rest)):
                    if fake._stop.wait(trickle_seconds):
                        return
                    self.wfile.write(rest[i:i + 1])
                    self.wfile.flush()

            def do_POST(self) -> None:
                raw = self.rfile.read(int(self.headers.get("Content-Length", 0) or 0))
                try:
                    fake.bodies.append(json.loads(raw))
                except ValueError:
                    fake.bodies.append({})
                key = self.headers.get("Authorization", "").removeprefix("Bearer ")
                fake.keys.append(key)
                fake.requests += 1
                m = fake.mode
                n = fake.bodies[-1].get("n", 1) if honour_n else 1
                if m == "ok":
                    self._send(200, _completion(*[reply] * n))
                elif m == "echo-key":
                    self._send(200, _completion(f"1. The key is {key}. [Yes]"))
                elif m == "body":
                    self._send(200, body)
                elif m == "trickle":
                    out = _completion("1. [Yes] it looks so")
                    head = (f"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\n"
                            f"Content-Length: {len(out)}\r\n\r\n").encode()
                    self._trickle(head, out)
                elif m == "trickle-headers":
                    self._trickle(b"", b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nX-Slow: " + b"x" * 500)
                elif m == "500":
                    self._send(500, _error(500, "The server had an error while processing your request.", "server_error"))
                elif m == "429":
                    self._send(429, _error(429, "Rate limit reached for requests", "requests"),
                               {"Retry-After": f"{retry_after:g}"})
                elif m == "401":
                    self._send(401, _error(401, "Incorrect API key provided.", "invalid_request_error"))
                elif m == "bad-json":
                    self._send(200, b'{"id": "chatcmpl-fake", "choices": [{"message": ')
                elif m == "empty-choices":
                    self._send(200, json.dumps({"id": "chatcmpl-fake", "object": "chat.completion", "choices": []}).encode())
                elif m == "prose":
                    self._send(200, _completion("I am not sure what you mean. Could you describe the picture again?"))
                elif m == "hang":
                    fake._stop.wait(hang_seconds)
                elif m == "drop":
                    self.connection.shutdown(socket.SHUT_RDWR)
                    self.close_connection = True

            def log_message(self, *args: object) -> None:
                pass

        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.httpd.handle_error = lambda *a: None  # clients that give up leave broken pipes
        self.base_url = f"http://127.0.0.1:{self.httpd.server_port}/v1"
        self._thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self.httpd.shutdown()
        self.httpd.server_close()

    def __enter__(self) -> FakeOpenAI:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


if __name__ == "__main__":
    server = FakeOpenAI(sys.argv[1] if len(sys.argv) > 1 else "ok")
    print(server.base_url, flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        server.close()
