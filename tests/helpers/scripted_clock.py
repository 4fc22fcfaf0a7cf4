"""A clock that tests move by hand (``clock.t``), for loops that take a ``clock`` callable."""


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t
