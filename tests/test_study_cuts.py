"""The paper study's seed-0 cuts stand on the committed records (results/paper).

`studies/paper.toml` flies every cell at seed 0 and cuts the strategies without hand-written replies
(augmented, baseline, cot) from seeds 1-2. The cut may only drop cells that more seeds cannot make
their model's closest: a closest approach is never below 0 m, so even with seeds 1-2 at 0 m in every
scenario a cell's 3-seed average would be a third of its seed-0 average, and for every cut cell that
is still farther than its model's closest cell flown to 3 seeds. A rerun that breaks this puts the
cells back in the screen.
"""
from __future__ import annotations

from pathlib import Path

from agent.compare.cells import overall
from agent.compare.study import load
from tests.paper_cells import paper_cells

ROOT = Path(__file__).resolve().parents[1]
CUT = ("augmented", "baseline", "cot")
MODELS = ("smollm2-135m", "gemma3-270m", "qwen2.5-coder-0.5b")


def test_no_cut_cell_could_become_its_models_closest_with_more_seeds():
    cells = paper_cells()
    scenarios = max(len(cell) for cell in cells.values())
    flown = {(j.model, j.strategy, j.mode) for j in load(ROOT / "studies/paper.toml").jobs if j.model}
    checked = 0
    for model in MODELS:
        screened = [c for k, c in cells.items() if k[0] == model and len(c) == scenarios
                    and min(len(row["values"]) for row in c.values()) >= 3]
        best = min(overall(c) for c in screened)
        for (m, strategy, mode), cell in cells.items():
            if m != model or strategy not in CUT:
                continue
            assert (model, strategy, mode) not in flown, (model, strategy, mode)
            assert len(cell) == scenarios, (model, strategy, mode)
            assert max(len(row["values"]) for row in cell.values()) == 1, "the bound is for seed 0 alone"
            assert overall(cell) / 3 > best, (model, strategy, mode, overall(cell), best)
            checked += 1
    # every seed-0 cell of those strategies in results/paper: SmolLM2 5, Gemma 3, Qwen 6 (the bare
    # call on the raw observation for Gemma and Qwen was flown in results/paper-cuts: all zero)
    assert checked == 14


def test_the_screen_keeps_both_few_shot_prompts_in_every_mode():
    cells = {(j.model, j.strategy, j.mode) for j in load(ROOT / "studies/paper.toml").jobs if j.model}
    for model in (*MODELS, "qwen2.5-coder-1.5b"):
        for strategy in ("augmented+fewshot", "compact+fewshot"):
            for mode in ("free", "text", "constrained"):
                assert (model, strategy, mode) in cells, (model, strategy, mode)
