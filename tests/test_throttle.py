"""Throttled warnings say how many they left out (rvd.base.throttle; the issue: 3 of 142 late-wrench
warnings were shown and nothing said the rest were suppressed)."""
from rvd.base.throttle import Throttle


def test_the_next_line_of_a_kind_says_how_many_were_suppressed():
    now = [0.0]
    th = Throttle(5.0, clock=lambda: now[0])
    shown = []
    for i in range(142):                      # one "arrived after its step ended" every 0.1 s
        now[0] = i / 10
        line = th("late", f"late wrench {i}")
        if line is not None:
            shown.append(line)
    assert shown[0] == "late wrench 0"
    assert shown[1] == "late wrench 50 (49 more like it suppressed in the last 5 s)"
    assert len(shown) == 3 and th.suppressed["late"] == 142 - 3
    assert th.pending() == {"late": 41}       # the ones after the last line: in the node's final summary
    assert th("other", "another kind") == "another kind"     # kinds are throttled apart
