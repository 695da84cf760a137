"""The history is trimmed to the token budget, keeping the system prompt and the pinned turns."""
from hypothesis import given, settings, strategies as st

from agent.conversation import MESSAGE_OVERHEAD, Conversation


def words(text: str) -> int:
    return len(text.split())


def test_trimming_keeps_system_and_pinned_turns_and_stays_under_budget():
    c = Conversation("system prompt words here", words, budget=120)
    c.add("user", "first observation " * 5, pinned=True)
    c.add("assistant", "manual reply " * 5, pinned=True)
    for i in range(40):
        c.add("user", f"observation {i} " + "x " * 8)
        c.add("assistant", f"reply {i}")
    msgs = c.messages()
    assert msgs[0] == {"role": "system", "content": "system prompt words here"}
    assert msgs[1]["content"].startswith("first observation") and msgs[2]["content"].startswith("manual reply")
    assert msgs[-1]["content"] == "reply 39" and msgs[-2]["content"].startswith("observation 39")
    assert c.tokens <= 120
    roles = [m["role"] for m in msgs[1:]]
    assert all(a != b for a, b in zip(roles, roles[1:])), roles  # still alternating


def test_trimming_frees_room_at_once_so_the_prefix_stays_stable():
    c = Conversation("s", words, budget=200, refill=0.5)
    prefixes = []
    for i in range(60):
        c.add("user", f"obs {i} " + "y " * 10)
        c.add("assistant", f"r {i}")
        prefixes.append(c.messages()[1]["content"])
    changes = sum(a != b for a, b in zip(prefixes, prefixes[1:]))
    assert changes <= 60 // 5  # the first kept turn changes rarely, not at every decision


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(1, 40), st.integers(1, 10), st.booleans()), min_size=1, max_size=40),
       st.integers(60, 400))
def test_any_history_ends_within_budget_with_the_newest_question_kept(turns, budget):
    c = Conversation("sys", words, budget=budget)
    for n_user, n_reply, pin in turns:
        c.add("user", "u " * n_user, pinned=pin)
        c.add("assistant", "a " * n_reply, pinned=pin)
    last_user, last_reply = turns[-1][0], turns[-1][1]
    newest = last_user + last_reply + 2 * MESSAGE_OVERHEAD
    # pinned turns included: only the exchange now may stand over the budget
    assert c.tokens <= max(budget, c._system_tokens + newest)
    assert c.messages()[-1]["content"] == "a " * last_reply
    roles = [m["role"] for m in c.messages()[1:]]
    assert roles[0] == "user" and all(a != b for a, b in zip(roles, roles[1:])), roles


def test_pinned_few_shot_turns_that_alone_overflow_give_way_oldest_first():
    """Three long few-shot exchanges in a small context: the oldest goes, the newest two stay."""
    c = Conversation("sys", words, budget=150)
    for k in range(3):
        c.add("user", f"example {k} " + "w " * 40, pinned=True)
        c.add("assistant", f"manual {k}", pinned=True)
    c.add("user", "now " * 10)
    contents = [m["content"] for m in c.messages()[1:]]
    assert c.tokens <= 150
    assert not any(x.startswith("example 0") for x in contents)
    assert contents[0].startswith("example 1") and contents[2].startswith("example 2")
    assert contents[-1].startswith("now")
