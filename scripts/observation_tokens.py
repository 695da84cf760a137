"""What each field of the PE1 observation text costs in prompt tokens (issue 31: "measure each
field's cost in tokens ... before cutting it").

    .venv/bin/python scripts/observation_tokens.py [--n 12]

For the two observation wordings the on-board models fly (`compact`, the untuned models' few-shot
prompt, and `tuned+discrete`'s vessel-frame text, the tuned models'), along the same predictive-
policy approaches the decision benchmark uses (PE1 E1-E4 I3, n observations 5 s apart each), it
prints each field (the text between "; ", and the closest-approach group's two parts), the tokens
the whole observation takes with each model's own tokenizer, and what leaving each field out saves
(tokens of the whole minus tokens without it; pieces do not add exactly at their boundaries).
The tokenizers are read from the GGUF files (vocab only, no weights), so it runs in seconds.
A token is prompt time: about 1.3 ms for the tuned SmolLM2 and 4-5 ms for the tuned Qwen on one
thread here (the cost models' per-new-prompt-token coefficient, results/calibration/).
"""
from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

MODELS = ("smollm2-135m-q4_0-mpc-dagger-merged", "qwen2.5-coder-0.5b-q4_0-mpc-discrete-merged")
SCENARIOS = ("pe1_e1_i3", "pe1_e2_i3", "pe1_e3_i3", "pe1_e4_i3")


def _spaces(model: str):
    """How many of a text's tokens are a lone space (both tokenizers give a space before a digit its own)."""
    import llama_cpp

    from backends.registry import get_entry, resolve_path

    llm = llama_cpp.Llama(str(resolve_path(get_entry(model))), vocab_only=True, verbose=False)
    return lambda text: sum(llm.detokenize([t]) == b" " for t in llm.tokenize(text.encode(), add_bos=False, special=False))


def _tokenizer(model: str):
    import llama_cpp

    from backends.registry import get_entry, resolve_path

    path = resolve_path(get_entry(model))
    if path is None:
        raise SystemExit(f"{model} is not on this machine: `make setup` makes it")
    llm = llama_cpp.Llama(str(path), vocab_only=True, verbose=False)
    return lambda text: len(llm.tokenize(text.encode(), add_bos=False, special=False))


def _fields(text: str) -> list[str]:
    """'t 45; d 1234; ...; closest in 30s: d1 12, evader ...' -> its fields, the closest group split."""
    parts = text.split("; ")
    head, _, tail = parts[-1].partition(": ")
    d1, _, rest = tail.partition(", ")
    return parts[:-1] + [head + ": " + d1, rest]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=12, help="observations per scenario")
    args = ap.parse_args(argv)

    from agent.games.pe1 import prompts
    from agent.games.pe1.features import observe
    from benchmarks.agent_bench import observations
    from sim import frames

    texts = {"compact": [], "tuned+discrete": []}
    for scenario in SCENARIOS:
        for obs in observations(args.n, scenario):
            f = observe(obs, roll_deg=frames.DEFAULT_ROLL_DEG)  # I3's measured roll (docs/kspdg.md)
            texts["compact"].append(prompts.compact_observation(f))
            texts["tuned+discrete"].append(prompts.vessel_observation(f))
    count = {m: _tokenizer(m) for m in MODELS}
    spaces = {m: _spaces(m) for m in MODELS}
    for style, obs_texts in texts.items():
        print(f"\n{style}: {len(obs_texts)} observations, e.g. `{obs_texts[len(obs_texts) // 2]}`\n")
        print("| field | e.g. | " + " | ".join(f"{m}: saved without it" for m in MODELS) + " |")
        print("|---|---|" + "---|" * len(MODELS))
        fields = _fields(obs_texts[0])
        for i, name in enumerate(fields):
            saved = []
            for m in MODELS:
                per = []
                for t in obs_texts:
                    fs = _fields(t)
                    per.append(count[m](t) - count[m]("; ".join(fs[:i] + fs[i + 1:])))
                saved.append(f"{statistics.mean(per):.1f}")
            label = name.split(" ")[0] if not name.startswith(("you", "closest")) else " ".join(name.split(" ")[:2])
            print(f"| `{label}` | `{_fields(obs_texts[len(obs_texts) // 2])[i]}` | " + " | ".join(saved) + " |")
        print("| the whole observation | | " + " | ".join(
            f"{statistics.mean(count[m](t) for t in obs_texts):.1f}" for m in MODELS) + " |")
        print("| of which lone spaces (before a number) | | " + " | ".join(
            f"{statistics.mean(spaces[m](t) for t in obs_texts):.1f}" for m in MODELS) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
