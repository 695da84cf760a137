"""Test-wide settings: the suite proves the project runs air-gapped.

Outbound sockets are refused by pytest-socket (only loopback is allowed, see pyproject's addopts)
and the Hugging Face hub is switched off, so a test that needs the network fails loudly.
"""
import os

os.environ["HF_HUB_OFFLINE"] = "1"
os.environ["TRANSFORMERS_OFFLINE"] = "1"
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
os.environ.setdefault("MPLBACKEND", "Agg")
