"""The KSPDG adapter under KSPDG's call pattern: the runner asks for an action at every step and
re-sends the latest; the agent decides every `interval`, in the scenario's body frame."""
import numpy as np
import pytest

import sim
from agent.kspdg import LLMOperatorAgent
from agent.games.pe1.policies import NaivePolicy


def fly_like_kspdgs_runner(agent, env, seed=0):
    """What kspdg.agent_api's ksp_interface_loop does: step with the latest non-None action."""
    obs, _ = env.reset(seed=seed)
    latest, sent = None, []
    while True:
        action = agent.get_action(list(map(float, obs)))
        if action is not None:
            latest = action
            sent.append(action)
        obs, _, term, trunc, info = env.step(latest)
        if term or trunc:
            return sent, obs, info


def test_lambert_flown_by_kspdgs_runner_captures():
    agent = LLMOperatorAgent(policy="lambert", scenario="pe1_e1_i3", idle_s=0.0)  # a synchronous stand-in runner
    sent, obs, info = fly_like_kspdgs_runner(agent, sim.make("pe1_e1_i3"))
    assert info["closest_approach"] < 50.0  # KSPDG's figure, sampled every 0.4 s step
    assert all(a["burn_vec"][3] == 0.4 for a in sent)
    times = [d.action["arrival_time"] is not None for d in agent.decisions]
    assert len(agent.decisions) == len(sent) and any(times)


def test_the_agent_decides_every_interval_and_keeps_the_runner_flying_in_between():
    class Counts(NaivePolicy):
        roll_deg = None
        calls = 0

        def decide(self, observation):
            self.calls += 1
            return super().decide(observation)

    op = Counts()
    agent = LLMOperatorAgent(op, scenario="pe1_e1_i4", interval=5.0, burn=2.0, idle_s=0.0)
    assert op.roll_deg == agent.roll_deg == 32.8  # the scenario's roll reaches the operator
    sent, obs, info = fly_like_kspdgs_runner(agent, sim.make("pe1_e1_i4", episode_timeout=20.0))
    assert op.calls == 4  # t = 0, 5, 10, 15
    # each decision, then a coast once its 2 s burn limit passes
    assert [a["burn_vec"][0] for a in sent] == [1.0, 0.0] * 4
    assert LLMOperatorAgent(NaivePolicy(), roll_deg=-5.0).roll_deg == -5.0
    assert LLMOperatorAgent(NaivePolicy()).roll_deg == 37.0  # PE1 I3's measured roll by default
