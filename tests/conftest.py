"""Test-wide settings: the suite proves the project runs air-gapped.

`make test` runs pytest through scripts/airgapped.py: a network namespace with loopback only, for
pytest and every process it starts (CLI, llama_cpp.server, Ray, pip), where the machine allows
it. In any case outbound sockets of the pytest process are refused by pytest-socket (only
loopback is allowed, see pyproject's addopts) and the Hugging Face hub is switched off, so a test
that needs the network fails loudly. The header of the run says which guard is in force.
"""
import os

import pytest

os.environ["HF_HUB_OFFLINE"] = "1"
os.environ["TRANSFORMERS_OFFLINE"] = "1"
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
os.environ.setdefault("MPLBACKEND", "Agg")


def pytest_report_header(config):
    mode = os.environ.get("LSO_AIRGAP")
    if mode == "netns":
        return "air-gap: network namespace, loopback only, for every process of the run"
    if mode == "socket-guard":
        return "air-gap: no network namespace on this machine; socket guard in the pytest process only"
    return "air-gap: socket guard in the pytest process only (`make test` adds a network namespace for every process)"


@pytest.fixture(scope="session")
def llama_server(tmp_path_factory):
    """One real llama_cpp.server (SmolLM2-135M) for the whole run; tests that kill a server start their own."""
    from tests.servers import LlamaServer

    server = LlamaServer(tmp_path_factory.mktemp("server") / "server.log").start()
    yield server
    server.stop()
