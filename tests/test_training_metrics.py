"""The held-out reply metrics `agent finetune` reports beside the loss: what greedy decoding would fly."""
from types import SimpleNamespace

import numpy as np
import pytest

from training.finetune import reply_metrics

P = -100  # the label of a prompt or padding position


def _pred(predictions, labels):
    return SimpleNamespace(predictions=np.array(predictions), label_ids=np.array(labels))


def test_a_reply_counts_as_exact_only_when_every_reply_token_is_the_models_top_choice():
    # position i predicts the token at i + 1; prompt positions (-100) are not scored
    labels = [[P, P, 7, 8, 9],   # reply 7 8 9, predicted at positions 1, 2, 3
              [P, P, 7, 8, 9],
              [P, 5, 6, P, P]]   # a shorter reply, padded
    predictions = [[0, 7, 8, 9, 0],   # all three right
                   [0, 7, 1, 9, 0],   # the middle token wrong
                   [5, 6, 3, 3, 3]]   # right; what it predicts after the reply does not count
    m = reply_metrics(_pred(predictions, labels))
    assert m["reply_exact"] == pytest.approx(2 / 3)
    assert m["token_accuracy"] == pytest.approx(7 / 8)


def test_examples_without_a_reply_token_are_left_out_of_the_exact_rate():
    m = reply_metrics(_pred([[0, 7, 0], [0, 0, 0]], [[P, P, 7], [P, P, P]]))
    assert m == {"reply_exact": 1.0, "token_accuracy": 1.0}
