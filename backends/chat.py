"""Chat templates for GGUF files: the file's own, or a named fallback for files that carry none.

Why own fallbacks: llama-cpp-python's built-in "gemma" format drops the system message, and the
system prompt is the operator's whole briefing; Gemma's official template folds it into the
first user turn, as here.
"""
from __future__ import annotations

from typing import Any

__all__ = ["TEMPLATES", "template_for"]

CHATML = (
    "{% for m in messages %}<|im_start|>{{ m['role'] }}\n{{ m['content'] }}<|im_end|>\n{% endfor %}"
    "{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}"
)
GEMMA = (
    "{{ bos_token }}{% if messages and messages[0]['role'] == 'system' %}"
    "{% set sys = messages[0]['content'] + '\n\n' %}{% set rest = messages[1:] %}"
    "{% else %}{% set sys = '' %}{% set rest = messages %}{% endif %}"
    "{% for m in rest %}<start_of_turn>{{ 'model' if m['role'] == 'assistant' else 'user' }}\n"
    "{% if loop.first %}{{ sys }}{% endif %}{{ m['content'] | trim }}<end_of_turn>\n{% endfor %}"
    "{% if add_generation_prompt %}<start_of_turn>model\n{% endif %}"
)
TEMPLATES = {"chatml": CHATML, "gemma": GEMMA}


def template_for(chat_format: str, metadata: dict[str, Any]) -> str:
    """The Jinja template for `chat_format` ("gguf" = the file's `tokenizer.chat_template`)."""
    if chat_format == "gguf":
        template = metadata.get("tokenizer.chat_template")
        if not template:
            raise ValueError("the GGUF has no tokenizer.chat_template; set chat_format to one of "
                             + ", ".join(TEMPLATES))
        return template
    if chat_format not in TEMPLATES:
        raise ValueError(f"unknown chat_format {chat_format!r}; use 'gguf' or one of {', '.join(TEMPLATES)}")
    return TEMPLATES[chat_format]
