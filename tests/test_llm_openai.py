"""The openai backend against a real OpenAI-compatible server (``transformers serve`` on
127.0.0.1 with the embedded GGUF), and fault injection with a loopback server of our own."""

import json
import os
import shutil
import socket
import subprocess
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import httpx
import pytest

from ihac_cli.envs import get_task
from ihac_cli.errors import UserError
from ihac_cli.llm.gateway import Gateway, LLMSettings
from ihac_cli.llm.local import embedded_model_path
from ihac_cli.llm.openai_backend import LLMServerError, OpenAIBackend

TASK = get_task("KIB")
OPTIONS = ["explore", "go to box, toggle box"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def served():
    """(base_url, model) of a transformers serve process pinned to the embedded GGUF."""
    exe = shutil.which("transformers")
    assert exe, "transformers serve is part of the test extra: pip install -e '.[test]'"
    path = embedded_model_path()
    model = f"{path.parent}:{path.name}"
    port = _free_port()
    proc = subprocess.Popen([exe, "serve", "--host", "127.0.0.1", "--port", str(port), "--device", "cpu", model],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**os.environ, "HF_HUB_OFFLINE": "1"})
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.time() + 240
        while True:
            try:
                if httpx.get(f"{base}/health", timeout=1).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            assert proc.poll() is None, "transformers serve exited"
            assert time.time() < deadline, "transformers serve did not come up"
            time.sleep(0.5)
        yield f"{base}/v1", model
    finally:
        proc.terminate()
        proc.wait(timeout=30)


@pytest.mark.parametrize("mode", ["sample", "choice"])
def test_real_server_gives_distributions_usage_and_cache_hits(served, tmp_path, mode):
    base_url, model = served
    settings = LLMSettings(backend="openai", mode=mode, model=model, base_url=base_url, samples=2, max_tokens=12,
                           cache_dir=str(tmp_path))
    gw = Gateway(settings)
    dist = gw.option_distribution(TASK, "Agent sees box, holds nothing.", OPTIONS)
    assert dist.shape == (2,) and dist.sum() == pytest.approx(1)
    first = gw.ledger.close_iteration()
    assert first["requests"] == (2 if mode == "sample" else 1)
    assert first["prompt_tokens"] > 100 and first["completion_tokens"] > 0  # from the server's usage
    fresh = Gateway(settings)  # a new process would see the same disk cache
    again = fresh.option_distribution(TASK, "Agent sees box, holds nothing.", OPTIONS)
    assert again.tolist() == dist.tolist()
    second = fresh.ledger.totals()
    assert second["requests"] == 0 and second["billed_tokens"] == 0 and second["cache_hits"] == first["requests"]
    assert second["requested_tokens"] == first["requested_tokens"]


def test_real_server_without_echo_logprobs_cannot_score(served, tmp_path):
    base_url, model = served
    gw = Gateway(LLMSettings(backend="openai", mode="score", model=model, base_url=base_url, cache_dir=None))
    with pytest.raises(LLMServerError, match="cannot score options"):
        gw.option_distribution(TASK, "Agent sees box, holds nothing.", OPTIONS)


# --- fault injection ------------------------------------------------------------------
CHAT_OK = {"choices": [{"index": 0, "message": {"role": "assistant", "content": "Answer : explore"}}],
           "usage": {"prompt_tokens": 50, "completion_tokens": 3}}


@pytest.fixture
def faulty():
    """A loopback server answering each POST with the next scripted behaviour."""
    script: list[str] = []
    seen: list[str] = []

    class Handler(BaseHTTPRequestHandler):
        def log_message(self, *args):
            pass

        def do_POST(self):
            self.rfile.read(int(self.headers.get("content-length", 0)))
            seen.append(self.headers.get("authorization", ""))
            what = script.pop(0) if script else "ok"
            if what == "hang":
                time.sleep(1.0)
                return
            if what == "close":
                self.connection.shutdown(socket.SHUT_RDWR)
                return
            code = {"ok": 200, "429": 429, "500": 500, "503": 503, "400": 400}[what]
            body = json.dumps(CHAT_OK if code == 200 else {"error": what}).encode()
            self.send_response(code)
            if code == 429:
                self.send_header("Retry-After", "0")
            self.send_header("content-type", "application/json")
            self.send_header("content-length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

    server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}/v1", script, seen
    server.shutdown()


def _backend(url, **kw):
    return OpenAIBackend(url, "m", api_key="sk-test", timeout=0.3, backoff=0.01, max_backoff=0.05, **kw)


def test_transient_failures_are_retried_until_an_answer(faulty):
    url, script, seen = faulty
    script += ["429", "500", "close", "hang", "503", "ok"]
    backend = _backend(url, max_retries=6)
    text, usage = backend.generate("p", "s", temperature=0, max_tokens=5, seed=0)
    assert text == "Answer : explore" and usage.prompt_tokens == 50
    assert backend.retries == 5 and seen[-1] == "Bearer sk-test"


def test_persistent_failure_ends_in_one_clear_error(faulty):
    url, script, _ = faulty
    script += ["500"] * 10
    backend = _backend(url, max_retries=2)
    with pytest.raises(LLMServerError) as info:
        backend.generate("p", "s", temperature=0, max_tokens=5, seed=0)
    msg = str(info.value)
    assert "failed 3 times (HTTP 500)" in msg and "--llm-base-url" in msg and "\n" not in msg
    assert "sk-test" not in msg


def test_client_errors_are_not_retried(faulty):
    url, script, _ = faulty
    script += ["400"]
    backend = _backend(url, max_retries=5)
    with pytest.raises(LLMServerError, match="HTTP 400"):
        backend.generate("p", "s", temperature=0, max_tokens=5, seed=0)
    assert backend.retries == 0


def test_unreachable_server_is_a_clear_error():
    backend = _backend(f"http://127.0.0.1:{_free_port()}/v1", max_retries=1)
    with pytest.raises(LLMServerError, match="check that it is running"):
        backend.generate("p", "s", temperature=0, max_tokens=5, seed=0)


def test_a_server_dying_mid_run_loses_nothing_and_the_run_resumes(faulty, tmp_path):
    """ihac trains against the loopback server; it dies (500 forever) during phase I; the run
    stops with one clear line, its files are intact, and it resumes once the server is back."""
    from typer.testing import CliRunner

    from ihac_cli.cli import app

    url, script, seen = faulty
    runner = CliRunner()
    args = ["train", "--env", "SDK", "--method", "ihac", "--iterations", "4", "--num-envs", "2", "--quiet",
            "--llm", "openai", "--llm-base-url", url, "--llm-model", "m", "--llm-mode", "choice",
            "--llm-cache", str(tmp_path / "cache"), "--runs-dir", str(tmp_path), "--run-name", "r",
            "--set", "pretrain_fraction=0.5", "--set", "trajectories_per_iteration=2", "--set", "checkpoint_every=1",
            "--set", "eval_every=100", "--set", "eval_episodes=1", "--set", "final_eval_episodes=2"]
    # Healthy for the first requests, then it dies: every later request fails.
    script += ["ok"] * 3 + ["500"] * 10_000
    died = runner.invoke(app, [*args, "--set", "llm_max_retries=1"])
    run = tmp_path / "r"
    assert died.exit_code == 2, died.output
    lines = [line for line in died.output.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and "failed 2 times (HTTP 500)" in lines[0]
    assert (run / "config.json").exists() and not (run / "result.json").exists()
    assert not list(run.rglob("*.tmp"))
    before = (run / "config.json").read_bytes()
    script.clear()  # the server is back
    resumed = runner.invoke(app, ["train", "--resume", str(run), "--quiet"])
    assert resumed.exit_code == 0, resumed.output
    assert (run / "config.json").read_bytes() == before
    rows = (run / "metrics.csv").read_text().splitlines()[1:]
    assert [r.split(",")[0] for r in rows] == ["1", "2", "3", "4"]
    assert json.loads((run / "result.json").read_text())["status"] == "finished"


def test_an_api_key_reaches_the_server_and_no_file(faulty, tmp_path, monkeypatch):
    """A canary key: sent as the Authorization header, and found in no file under the run
    directory or the prompt cache, nor in the output."""
    from typer.testing import CliRunner

    from ihac_cli.cli import app

    url, _, seen = faulty
    canary = "sk-canary-7f3a9c1e"
    monkeypatch.setenv("OPENAI_API_KEY", canary)
    result = CliRunner().invoke(app, [
        "train", "--env", "SDK", "--method", "llmxhrl", "--iterations", "2", "--num-envs", "2", "--quiet",
        "--llm", "openai", "--llm-base-url", url, "--llm-model", "m", "--llm-mode", "choice",
        "--llm-cache", str(tmp_path / "cache"), "--runs-dir", str(tmp_path / "runs"),
        "--set", "trajectories_per_iteration=2", "--set", "eval_every=100", "--set", "eval_episodes=1",
        "--set", "final_eval_episodes=1"])
    assert result.exit_code == 0, result.output
    assert seen and all(h == f"Bearer {canary}" for h in seen)
    files = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert len(files) > 5 and not any(canary.encode() in p.read_bytes() for p in files)
    assert canary not in result.output


def test_an_api_key_is_not_sent_over_plain_http_off_loopback():
    with pytest.raises(UserError, match="refusing to send the API key over plain HTTP"):
        OpenAIBackend("http://192.0.2.1:8000/v1", "m", api_key="sk-x")
    OpenAIBackend("http://192.0.2.1:8000/v1", "m", api_key="sk-x", allow_insecure=True)  # said so explicitly
    OpenAIBackend("https://api.example.org/v1", "m", api_key="sk-x")
    OpenAIBackend("http://localhost:8000/v1", "m", api_key="sk-x")
    OpenAIBackend("http://192.0.2.1:8000/v1", "m")  # no key, nothing to leak


@pytest.fixture
def misbehaving():
    """A loopback server that misbehaves in the ways real servers and proxies do."""
    script: list[str] = []
    hits = {"n": 0}

    class Handler(BaseHTTPRequestHandler):
        def log_message(self, *args):
            pass

        def _send(self, code, body, ctype="application/json", length=None, headers=()):
            self.send_response(code)
            for k, v in headers:
                self.send_header(k, v)
            self.send_header("content-type", ctype)
            self.send_header("content-length", str(len(body) if length is None else length))
            self.end_headers()
            self.wfile.write(body)

        def do_POST(self):
            self.rfile.read(int(self.headers.get("content-length", 0)))
            hits["n"] += 1
            what = script.pop(0) if script else "ok"
            ok = json.dumps(CHAT_OK).encode()
            if what == "ok":
                self._send(200, ok)
            elif what == "slow":
                time.sleep(1.0)
                self._send(200, ok)
            elif what == "truncated":
                self._send(200, ok[: len(ok) // 2])
            elif what == "html":
                self._send(200, b"<html><body>502 Bad Gateway</body></html>", "text/html")
            elif what == "shape":
                self._send(200, b"[1, 2, 3]")
            elif what == "nochoices":
                self._send(200, b'{"id": "x"}')
            elif what == "nousage":
                self._send(200, json.dumps({k: v for k, v in CHAT_OK.items() if k != "usage"}).encode())
            elif what == "midbody":
                self._send(200, ok[:10], length=len(ok))  # promises more than it sends, then hangs up
                self.connection.shutdown(socket.SHUT_RDWR)
            elif what == "429":
                self._send(429, b'{"error": "slow down"}', headers=[("Retry-After", "0")])

    server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield f"http://127.0.0.1:{server.server_address[1]}/v1", script, hits
    server.shutdown()


@pytest.mark.parametrize("fault", ["slow", "truncated", "html", "midbody", "429"])
def test_transient_misbehaviour_is_retried_and_billed_once(misbehaving, tmp_path, fault):
    url, script, hits = misbehaving
    script += [fault] * 3  # then healthy
    gw = Gateway(LLMSettings(backend="openai", mode="choice", model="m", base_url=url, cache_dir=None),
                 backend=_backend(url, max_retries=4))
    dist = gw.option_distribution(TASK, "Agent sees box, holds nothing.", OPTIONS)
    assert dist.sum() == pytest.approx(1.0) and hits["n"] == 4
    totals = gw.ledger.totals()
    assert totals["requests"] == 1 and totals["prompt_tokens"] == CHAT_OK["usage"]["prompt_tokens"]


@pytest.mark.parametrize("fault,needle", [("html", "failed 3 times (a non-JSON answer)"),
                                          ("429", "failed 3 times (HTTP 429)"),
                                          ("shape", "not an object"), ("nochoices", "without choices")])
def test_persistent_misbehaviour_is_one_clear_error(misbehaving, fault, needle):
    url, script, _ = misbehaving
    script += [fault] * 10
    with pytest.raises(LLMServerError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        _backend(url, max_retries=2).generate("p", "s", temperature=0, max_tokens=5, seed=0)


def test_an_answer_without_usage_is_taken_with_a_warning(misbehaving, capsys):
    url, script, _ = misbehaving
    script += ["nousage"]
    text, usage = _backend(url).generate("p", "s", temperature=0, max_tokens=5, seed=0)
    assert text and usage.prompt_tokens == 0
    assert "reports no token usage" in capsys.readouterr().err
