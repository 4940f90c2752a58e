"""Whose data could have reached a robot of a living fleet (its contact ceiling's members):
directly or second-hand, in time order, through the exchanges that taught it (issue 30)."""

from __future__ import annotations

from fleet.modes.living.references import contacts


def _ex(student: str, teacher: str, asked_t: int, ended_t: int) -> dict:
    return {"student": student, "teacher": teacher, "asked_t": asked_t, "ended_t": ended_t,
            "outcome": "learned"}


def test_knowledge_travels_forward_in_time_only():
    # a learns from b at t=1; c learns from a at t=5: c holds a's and b's data
    # d learnt from c at t=3, before c knew a or b: d holds c's only
    got = contacts("abcd", [_ex("a", "b", 1, 2), _ex("c", "a", 5, 6), _ex("d", "c", 3, 4)])
    assert got == {"a": {"a", "b"}, "b": {"b"}, "c": {"a", "b", "c"}, "d": {"c", "d"}}


def test_a_teacher_passes_on_what_it_held_when_it_answered():
    # b distils from c at tick 4; a asked b at tick 3 (answered from b's tick-3 model): no c
    got = contacts("abc", [_ex("b", "c", 2, 4), _ex("a", "b", 3, 5)])
    assert got["a"] == {"a", "b"}
    # asked at the tick b distilled c's answer: b answers after distilling, c's data goes along
    got = contacts("abc", [_ex("b", "c", 2, 4), _ex("a", "b", 4, 5)])
    assert got["a"] == {"a", "b", "c"}


def test_pss_growth_counts_the_last_three_quarters_while_every_process_runs():
    from fleet.modes.living.memory import growth

    up = [(i, 2, 100 + i, 50) for i in range(3)]  # start-up: two processes of ten
    run = [(10 + i, 10, 1000 + (100 if i >= 30 else 0), 200) for i in range(40)]
    down = [(60, 1, 50, 0)]  # shut-down
    g = growth(up + run + down)
    assert g == {"last_three_quarters_pct": 10.0, "supervisor_pct": 0.0}
    assert growth(run[:5])["last_three_quarters_pct"] is None  # too few samples to say
