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


def from_os_error(err: OSError) -> McfxError | None:
    """A full disk, a read-only file system or a permission problem as a one-line user error with the fix;
    None for other OS errors (those are bugs or stranger trouble and keep their traceback)."""
    import errno

    where = f": {err.filename}" if getattr(err, "filename", None) else ""
    if err.errno in (errno.ENOSPC, errno.EDQUOT):
        return McfxError(f"no space left on the device{where}",
                         "free some space or choose another -o, then run the same command again: finished stages "
                         "are kept")
    if err.errno == errno.EROFS:
        return McfxError(f"read-only file system{where}", "choose a writable output folder with -o")
    if err.errno in (errno.EACCES, errno.EPERM):
        return McfxError(f"permission denied{where}", "check the permissions of that path, or choose another -o")
    return None
