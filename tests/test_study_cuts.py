"""The paper study's cuts on what was flown stand on the committed records (results/paper).

`studies/paper.toml` flew every cell at seed 0, then cut the strategies without hand-written replies
(augmented, baseline, cot) from seeds 1-2, and later the free replies that fewer than 3 seeds already
settle (the 1.5B model's on the paper's prompt at seed 0, the small models' on the compact prompt
at seeds 0-1). A cut may only drop a cell that more seeds cannot make its model's closest: a
closest approach is never below 0 m, so a cell flown at k of its 3 seeds ends with a 3-seed average
of at least k/3 of today's, even if every seed to come ends at 0 m; for every cut cell that is still
farther than its model's closest cell flown to 3 seeds. A rerun that breaks this puts the cells
back in the screen.
"""
from __future__ import annotations

from pathlib import Path

from comparison.reading.cells import overall
from comparison.running.study import load
from tests.paper_cells import paper_cells, screened

ROOT = Path(__file__).resolve().parents[1]
CUT = ("augmented", "baseline", "cot")
MODELS = ("smollm2-135m", "gemma3-270m", "qwen2.5-coder-0.5b", "qwen2.5-coder-1.5b")
# cut on the same bound where a cell has k of 3 seeds (its 3-seed average is at least k/3 of today's)
CUT_CELLS = (("qwen2.5-coder-1.5b", "augmented+fewshot", "free"),
             *((model, "compact+fewshot", "free") for model in MODELS[:3]))


def _study_cells() -> set[tuple[str, str, str]]:
    """(model, strategy, mode) of every cell studies/paper.toml still flies."""
    return {(j.model, j.strategy, j.mode) for j in load(ROOT / "studies/paper.toml").jobs if j.model}


def _cut(model: str, strategy: str, mode: str) -> bool:
    return strategy in CUT or (model, strategy, mode) in CUT_CELLS


def test_no_cut_cell_could_become_its_models_closest_with_more_seeds():
    cells = paper_cells()
    scenarios = max(len(cell) for cell in cells.values())
    screen, flown = screened(cells), _study_cells()
    checked = 0
    for model in MODELS:
        best = min(overall(c) for k, c in screen.items() if k[0] == model)
        for (m, strategy, mode), cell in cells.items():
            if m != model or not _cut(m, strategy, mode):
                continue
            assert (model, strategy, mode) not in flown, (model, strategy, mode)
            assert len(cell) == scenarios, (model, strategy, mode)
            seeds = {len(row["values"]) for row in cell.values()}
            assert len(seeds) == 1 and seeds <= {1, 2}, "the bound needs the same k < 3 seeds a scenario"
            assert overall(cell) * seeds.pop() / 3 > best, (model, strategy, mode, overall(cell), best)
            checked += 1
    # every seed-0 cell of those strategies in results/paper: SmolLM2 5, Gemma 3, Qwen 6 (the bare
    # call on the raw observation for Gemma and Qwen was flown in results/paper-cuts: all zero),
    # and the four CUT_CELLS
    assert checked == 18


def test_the_screen_keeps_both_few_shot_prompts_in_every_mode_but_the_cut_cells():
    cells = _study_cells()
    for model in MODELS:
        for strategy in ("augmented+fewshot", "compact+fewshot"):
            for mode in ("free", "text", "constrained"):
                assert ((model, strategy, mode) in cells) != ((model, strategy, mode) in CUT_CELLS), \
                    (model, strategy, mode)
