"""A real llama_cpp.server on 127.0.0.1 serving SmolLM2-135M, for the openai engine's tests, and a
fault-injecting proxy that sits in front of it (the real server's replies, rewritten on cue)."""
from __future__ import annotations

import http.client
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

ALIAS = "smollm2"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LlamaServer:
    """`python -m llama_cpp.server` with SmolLM2-135M; `kill()` it like a crash, `start()` it again."""

    def __init__(self, log: Path, *, port: int | None = None, alias: str = ALIAS, api_key: str | None = None) -> None:
        from backends.registry import get_entry, model_path

        self.port = port or free_port()
        self.url = f"http://127.0.0.1:{self.port}/v1"
        self.log = log
        self.cmd = [sys.executable, "-m", "llama_cpp.server", "--model", str(model_path(get_entry("smollm2-135m"))),
                    "--host", "127.0.0.1", "--port", str(self.port), "--n_ctx", "2048", "--n_threads", "2",
                    "--model_alias", alias] + (["--api_key", api_key] if api_key else [])
        self.proc: subprocess.Popen | None = None

    def start(self, timeout: float = 90.0) -> "LlamaServer":
        with open(self.log, "a") as out:
            self.proc = subprocess.Popen(self.cmd, stdout=out, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + timeout
        while True:
            try:
                urllib.request.urlopen(self.url + "/models", timeout=2)
                return self
            except urllib.error.HTTPError:  # it answered (401 without the key): it is up
                return self
            except OSError:
                if self.proc.poll() is not None or time.monotonic() > deadline:
                    self.stop()
                    raise RuntimeError(f"llama_cpp.server did not start: {self.log.read_text()[-2000:]}")
                time.sleep(0.2)

    def kill(self) -> None:
        """SIGKILL, as a crash would: no goodbye to open connections."""
        if self.proc and self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=10)

    def stop(self) -> None:
        if self.proc and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.kill()


Mutation = Callable[[dict[str, Any]], dict[str, Any]]


class FaultProxy:
    """An OpenAI-compatible endpoint on 127.0.0.1 that forwards to `upstream` and, for the n-th
    successful chat completion in `faults`, rewrites the reply (or delays it) before returning it."""

    def __init__(self, upstream: str) -> None:
        self.upstream = upstream.removesuffix("/v1")
        self.faults: dict[int, Mutation | float] = {}
        self.served = 0
        proxy = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: Any) -> None:
                pass

            def _forward(self, method: str) -> None:
                body = self.rfile.read(int(self.headers.get("Content-Length") or 0)) if method == "POST" else None
                host, port = proxy.upstream.removeprefix("http://").split(":")
                conn = http.client.HTTPConnection(host, int(port), timeout=120)
                headers = {k: v for k, v in self.headers.items() if k.lower() in ("content-type", "authorization")}
                conn.request(method, self.path, body=body, headers=headers)
                resp = conn.getresponse()
                data = resp.read()
                if method == "POST" and self.path.endswith("/chat/completions") and resp.status == 200:
                    fault = proxy.faults.get(proxy.served)
                    proxy.served += 1
                    if isinstance(fault, (int, float)):
                        time.sleep(fault)
                    elif fault is not None:
                        data = json.dumps(fault(json.loads(data))).encode()
                try:
                    self.send_response(resp.status)
                    self.send_header("Content-Type", resp.getheader("Content-Type") or "application/json")
                    self.send_header("Content-Length", str(len(data)))
                    self.end_headers()
                    self.wfile.write(data)
                except (BrokenPipeError, ConnectionResetError):  # the client gave up (its timeout)
                    pass

            def do_POST(self) -> None:
                self._forward("POST")

            def do_GET(self) -> None:
                self._forward("GET")

        class Server(ThreadingHTTPServer):
            daemon_threads = True

            def handle_error(self, request: Any, client_address: Any) -> None:
                pass  # a client that timed out, or the server interrupting a request it superseded

        self._server = Server(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self._server.server_address[1]}/v1"
        threading.Thread(target=self._server.serve_forever, daemon=True).start()

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()


def reply_text(text: str) -> Mutation:
    """The model's message becomes `text`, with no tool call."""
    def mutate(resp: dict[str, Any]) -> dict[str, Any]:
        msg = resp["choices"][0]["message"]
        msg["content"], msg["tool_calls"] = text, None
        return resp
    return mutate


def tool_arguments(arguments: str) -> Mutation:
    """The model's tool call keeps its name and gets `arguments` (a JSON string)."""
    def mutate(resp: dict[str, Any]) -> dict[str, Any]:
        resp["choices"][0]["message"]["tool_calls"][0]["function"]["arguments"] = arguments
        return resp
    return mutate


class FakeOpenAI:
    """A stand-in for the paid OpenAI service on 127.0.0.1, speaking its wire format
    (POST /v1/chat/completions, GET /v1/models): each request's headers are kept in `requests`, and
    each completion is `reply(request_body)`, a chat.completion dict (`tool_reply` and `text_reply`
    build one), or an `(http status, message)` pair for an OpenAI-style error body."""

    def __init__(self, reply: Callable[[dict[str, Any]], Any]) -> None:
        self.reply = reply
        self.requests: list[dict[str, Any]] = []
        fake = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: Any) -> None:
                pass

            def _send(self, status: int, body: dict[str, Any]) -> None:
                data = json.dumps(body).encode()
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def do_GET(self) -> None:
                fake.requests.append({"path": self.path, "headers": dict(self.headers.items()), "body": None})
                self._send(200, {"object": "list", "data": [{"id": "fake", "object": "model", "owned_by": "tests"}]})

            def do_POST(self) -> None:
                body = json.loads(self.rfile.read(int(self.headers.get("Content-Length") or 0)) or b"{}")
                fake.requests.append({"path": self.path, "headers": dict(self.headers.items()), "body": body})
                out = fake.reply(body)
                if isinstance(out, tuple):
                    status, message = out
                    self._send(status, {"error": {"message": message, "type": "invalid_request_error",
                                                  "param": None, "code": None}})
                else:
                    self._send(200, out)

        class Server(ThreadingHTTPServer):
            daemon_threads = True

        self._server = Server(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self._server.server_address[1]}/v1"
        threading.Thread(target=self._server.serve_forever, daemon=True).start()

    def authorizations(self) -> list[str | None]:
        """The Authorization header of every request, in order."""
        return [next((v for k, v in r["headers"].items() if k.lower() == "authorization"), None) for r in self.requests]

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()


def _completion(message: dict[str, Any], finish: str) -> dict[str, Any]:
    return {"id": "chatcmpl-fake", "object": "chat.completion", "created": int(time.time()), "model": "fake",
            "choices": [{"index": 0, "message": {"role": "assistant", **message}, "finish_reason": finish,
                         "logprobs": None}],
            "usage": {"prompt_tokens": 100, "completion_tokens": 12, "total_tokens": 112}}


def tool_reply(name: str, arguments: str) -> dict[str, Any]:
    """A chat.completion whose message calls tool `name` with `arguments` (a string, as OpenAI sends it)."""
    return _completion({"content": None, "tool_calls": [{"id": "call_fake", "type": "function",
                                                         "function": {"name": name, "arguments": arguments}}]},
                       "tool_calls")


def text_reply(text: str) -> dict[str, Any]:
    """A chat.completion whose message is plain text."""
    return _completion({"content": text}, "stop")
