"""The action message codec: refusals by name and float32 actions out."""
import numpy as np
import pytest

from ha_msgs_py.codecs import action_to_msg, msg_to_action
from ha_msgs_py.errors import CodecError


def test_actions_decode_as_float32_and_bad_actions_are_refused_by_name():
    a = np.array([0.1, -0.05, 0.04, 0.2, 0.0, 0.0])  # float64 in
    out = msg_to_action(action_to_msg(a, 3))
    assert out.dtype == np.float32 and np.allclose(out, a)
    for bad in ([0.0] * 5, [np.nan, 0, 0, 0, 0, 0]):
        with pytest.raises(CodecError,
                           match=r"^action must be 6 finite numbers \(w, Δw\), got \["):
            action_to_msg(np.asarray(bad, np.float64), 1)
