"""A clock for writing test logs: every `now()` is a step later, so the messages' log times stay in order."""


class TickingClock:
    def __init__(self, step_s: float = 1e-3):
        self.t, self.step_s = 0.0, step_s

    def now(self) -> float:
        self.t += self.step_s
        return self.t
