"""The command-line plumbing: tyro's boxed errors become one line, however long the message."""

import pytest

from mjx_peg.usage import UsageError, _boxed_message, parse_dataclass_args
from train.config import PRESETS, TrainConfig

WRAPPED = """╭─ Value error ────────────────────────────────────────────────────────────────╮
│ Error parsing env: position_pegs: (3, 12): the 'fls' layout's pegs are 0 to  │
│ 11                                                                           │
│ ──────────────────────────────────────────────────────────────────────────── │
│ For full helptext, see mjx-peg train --help                                  │
╰──────────────────────────────────────────────────────────────────────────────╯
"""
ASCII = """+- Unrecognized options ----------------------+
| Unrecognized options: --nope                |
| ------------------------------------------- |
| For full helptext, run mjx-peg train --help |
+---------------------------------------------+
"""


def test_a_message_wrapped_over_rows_is_joined_and_the_box_dropped():
    assert _boxed_message(WRAPPED) == "Error parsing env: position_pegs: (3, 12): the 'fls' layout's pegs are 0 to 11"
    assert _boxed_message(ASCII) == "Unrecognized options: --nope"
    assert _boxed_message("plain text\n") == "plain text"


def test_a_bad_config_value_is_one_line_with_the_whole_message():
    argv = ["--env.layout", "fls", "--env.position-pegs", "3", "12"]
    with pytest.raises(UsageError) as error:
        parse_dataclass_args(TrainConfig, argv, prog="mjx-peg train", default=PRESETS["tiny"])
    message = str(error.value)
    assert "\n" not in message
    assert message.endswith("position_pegs: (3, 12): the 'fls' layout's pegs are 0 to 11 (see mjx-peg train --help)")
