"""`swarm_ros.ask`: a request that gets no answer is made again, and the wait has a deadline."""

from __future__ import annotations

from concurrent.futures import Future

from swarm_ros.ask import ask


def test_an_unanswered_request_is_made_again_and_the_first_answer_is_taken() -> None:
    made: list[Future] = []

    def send() -> Future:
        made.append(Future())
        return made[-1]

    def spin_once(_seconds: float) -> None:  # the third request is answered (the lost first two)
        if len(made) == 3 and not made[2].done():
            made[2].set_result("answer")

    assert ask(send, spin_once, timeout=5.0, again=0.01) == ("answer", 3)


def test_no_answer_gives_up_at_the_deadline() -> None:
    made: list[Future] = []

    def send() -> Future:
        made.append(Future())
        return made[-1]

    answer, count = ask(send, lambda s: None, timeout=0.2, again=0.05)
    assert answer is None and count == len(made) and 3 <= count <= 5
