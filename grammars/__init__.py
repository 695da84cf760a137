"""Reply formats for the operator: GBNF grammars and JSON schemas (one source of truth, the files
in this folder), the actions they encode, and the strict and tolerant parsers.

    fmt = action_format("apply_throttle", reasoning=True, reasoning_max_chars=120)
    fmt.gbnf, fmt.json_schema, fmt.tool, fmt.instructions
    fmt.parse('{"reasoning": "close in", "throttle": [0.5, -0.25, 0]}')  # -> ThrottleAction
"""
from grammars.actions import DT, FT, RT, Action, DiscreteAction, ParseError, ThrottleAction
from grammars.formats import NAMES, ActionFormat, action_format

__all__ = ["action_format", "ActionFormat", "Action", "ThrottleAction", "DiscreteAction", "ParseError",
           "NAMES", "FT", "RT", "DT"]
