"""The language-model operator: strategies, the control loop and the `agent` CLI.

    import sim, backends
    from agent import LLMOperator, run_episode

    operator = LLMOperator(backends.load("smollm2-135m"), "augmented+fewshot")
    result = run_episode(sim.make("pe1_e3_i3"), operator, seed=0, transcript="run.jsonl")
"""
from agent.loop import run_episode
from agent.operator import Command, LLMOperator, OperatorDecision
from agent.games import make_policy
from agent.games.pe1.policies import NaivePolicy, PredictivePolicy
from agent.results import EpisodeResult
from agent.strategies import Strategy, StrategyError, parse as parse_strategy

__all__ = [
    "Command", "EpisodeResult", "LLMOperator", "NaivePolicy", "OperatorDecision", "PredictivePolicy",
    "Strategy", "StrategyError", "make_policy", "parse_strategy", "run_episode",
]
