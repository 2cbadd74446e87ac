"""Errors a user can cause. The CLI turns each into one line on stderr and a non-zero exit."""


class McfxError(Exception):
    """A problem with the user's input or environment, with a hint that says how to fix it."""

    exit_code = 2

    def __init__(self, problem: str, hint: str = ""):
        super().__init__(problem)
        self.problem = problem
        self.hint = hint

    def one_line(self) -> str:
        return f"error: {self.problem}" + (f" ({self.hint})" if self.hint else "")


class NoParallaxError(McfxError):
    """The camera does not translate enough for depth from motion parallax."""

    exit_code = 3


class WorkspaceBusyError(McfxError):
    """Another process holds the workspace lock."""

    exit_code = 4
